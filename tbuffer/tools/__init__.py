"""Tools built on the model and the renderers: the CLI, image comparison, validation,
benchmarks, the paper's figures and batch jobs. Nothing in the renderers imports them."""
