"""Small helpers shared by the rooms: atomic files, rotations, CLI argument types, benchmarks."""
