"""``python -m nerfloc_core.likelihood_study``: ``nerfloc likelihood-study`` (:func:`nerfloc_core.cli.likelihood_study.main`)."""

from nerfloc_core.cli.likelihood_study import main

main()
