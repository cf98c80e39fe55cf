"""The ``lspe-offline`` command: one module per verb, each with ``register(subparsers)``."""
