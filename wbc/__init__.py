"""wbc: whole-body motion tracker for the Unitree G1 trained on terrainforge datasets."""
