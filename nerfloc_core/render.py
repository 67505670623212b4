"""``python -m nerfloc_core.render``: the ``nerfloc render`` command (:mod:`nerfloc_core.cli.render`)."""

if __name__ == "__main__":
    from nerfloc_core.cli.render import main

    main()
