"""The human audit of annotations: a stratified sample, previews, a local judging page, the report.

- `sampling`: draw the sample (stratified by clip category, seeded) into an audit folder tied to
  the dataset's hash.
- `render`: MuJoCo offscreen previews (key contact frames with the boxes, a GIF of the clip).
- `verdicts`: validation and atomic storage of each verdict.
- `server`: the local page (stdlib `http.server`) and its JSON API.
- `report`: accuracy per category with Wilson intervals, beside the report's own table.
- `run`: what `terrainforge audit` does, behind the Typer wiring.
"""
