"""skinframe's built-in plugins (installed as the package ``skinframe_plugins``)."""
