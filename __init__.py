# Entry point when the repository itself is installed as a Blender extension.
if __package__:
    from .blender_addon import register, unregister  # noqa: F401
else:
    # imported by path as a plain module: pytest does so with the checkout's own
    # __init__.py when the folder's name is not a Python identifier ("silhouette-mocap")
    from blender_addon import register, unregister  # noqa: F401
