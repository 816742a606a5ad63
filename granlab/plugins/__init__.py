"""Built-in plugins. Each module registers through the same hooks as a third party."""
