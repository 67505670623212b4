"""``python -m nerfloc_core.track``: ``nerfloc track`` (:func:`nerfloc_core.cli.track.main`)."""

from nerfloc_core.cli.track import main

main()
