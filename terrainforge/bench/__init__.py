"""Annotation accuracy benchmark: our 3D primitives vs a 2.5D height-field baseline, on synthetic
scenes with exact ground truth and on real flat clips (`terrainforge bench`).

`scenes`    the scene families (seeded `generate(seed) -> (Motion, Terrain)`) and their truth points
`raster`    plan grids, box columns, the `Surface` view shared by truth, our boxes and the baseline
`baseline`  the SceneBot/TIP-style height field (plateaus, merging, carving)
`collide`   robot-vs-terrain penetration in MuJoCo (boxes as geoms, the height field as column boxes)
`metrics`   every metric, computed the same way for each method
`run`       the suite: instances, aggregation, the report (table, Markdown, JSON) and plots
`plots`     the PNG figures
"""
