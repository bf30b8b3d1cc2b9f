"""The OpenCL T-Buffer renderer: one host module per pipeline stage, each paired with its
kernel in cl/ (see docs/ARCHITECTURE.md). `Renderer` runs the stages in order."""
