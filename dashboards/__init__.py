"""The results dashboard: one self-contained static HTML page (`page.render_page`), written by
`python -m orchestrator.aggregate RESULTS --out DIR` as `DIR/index.html`."""
