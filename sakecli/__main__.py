"""``python -m sakecli``: the ``sake`` command."""

from .cli.main import console_main

if __name__ == "__main__":  # pragma: no cover
    console_main()
