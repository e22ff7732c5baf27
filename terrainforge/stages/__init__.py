"""The pipeline stages, one module each; a stage imports the shared evidence types from
`terrainforge.stages.evidence` and never another stage."""
