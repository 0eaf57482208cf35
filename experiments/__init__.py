"""The experiments: the registry, the run context, one module (or package) per paper figure and study."""
