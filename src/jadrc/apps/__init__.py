"""Applications built on the shared loop driver and tuner (the MEMS gyroscope)."""
