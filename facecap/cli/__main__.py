"""``python -m facecap.cli``: the ``facecap`` command."""

from facecap.cli import main

main()
