"""The sub-commands of ``gearshift``, one module per job; each ``register`` adds its parsers."""
