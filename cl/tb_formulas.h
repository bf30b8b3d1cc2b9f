/* The relativistic formulas the kernels share, each written once over the operations of a
 * 3-vector type: MAKE(x, y, z), DOT(a, b), ADD(a, b), SUB(a, b), SCALE(k, a). Each variant
 * is one line that names its type's operations:
 *   float3      ray_direction_in_frame        tb_relativity.h   (resolve's general shading)
 *   S3          s3_ray_direction              tb_scalar.h       (resolve's plain runs)
 *   16 lanes    camera_ray_lanes              tb_lanes.h        (cluster cull, vertex images)
 * and the OpenGL back end's GLSL takes the same text. The double-precision hit distance
 * (tb_precise.h precise_ray_direction) keeps a form of its own on purpose: it has beta and
 * |beta|^2 in double, not the float boost rows, and any other form changes T and Z in their
 * last bits. tests/test_formulas.py runs every variant against tbuffer/tools/reference.py.
 * The operations are functions, never operators here: contraction (FP_CONTRACT) then
 * stays with each type's own definitions, so the variants are bit-identical to the code
 * they replaced. */
#ifndef TB_FORMULAS_H
#define TB_FORMULAS_H

/* Backward null ray: S direction d (unit) -> S' direction D' = A d + gamma beta, with A the
 * symmetric spatial boost (rows a0, a1, a2). |D'| = gamma (1 + d.beta) = 1 / Doppler
 * factor; a hit at parameter s of x'_from + s D' is at S-distance s. */
#define TB_RAY_DIRECTION(MAKE, DOT, ADD, a0, a1, a2, gbeta, d) \
    ADD(MAKE(DOT(a0, d), DOT(a1, d), DOT(a2, d)), gbeta)

/* Inverse aberration, not normalised: the S direction of a backward ray whose S'
 * direction is the unit n_object is this over its length (bhat: the unit of beta):
 * n' + (gamma - 1)(n'.bhat) bhat - gamma beta. */
#define TB_CAMERA_RAY(DOT, ADD, SUB, SCALE, n_object, bhat, gbeta, gamma) \
    SUB(ADD(n_object, SCALE(((gamma) - 1.0f) * DOT(n_object, bhat), bhat)), gbeta)

#endif
