"""Layer 2: robot profiles (YAML), URDF models, FK, limits and joint sampling."""
