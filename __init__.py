# Entry point when the repository itself is installed as a Blender extension.
from .blender_addon import register, unregister  # noqa: F401
