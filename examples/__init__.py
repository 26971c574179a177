"""Examples of user-defined controllers and plants for heli_jax (importable as ``examples.*``
from the repository root)."""
