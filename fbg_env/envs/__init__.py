"""Environment classes (one module per version)."""
