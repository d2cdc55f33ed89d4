"""Sub-commands of ``uav-harvest``: one module each, each with ``register(subparsers)``."""
