"""Reference tests run in float64; the float32 path is exercised explicitly where noted."""

import jax

jax.config.update("jax_enable_x64", True)
