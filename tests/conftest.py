"""Reference tests run in float64; the float32 path is exercised explicitly where noted."""

import jax

jax.config.update("jax_enable_x64", True)
# two CPU devices, so the sharded sweep is tested against the single-device one
jax.config.update("jax_num_cpu_devices", 2)
