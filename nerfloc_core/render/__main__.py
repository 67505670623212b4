"""``python -m nerfloc_core.render``: ``nerfloc render`` (:func:`nerfloc_core.cli.render.main`)."""

from nerfloc_core.cli.render import main

main()
