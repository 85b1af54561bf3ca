"""``python -m service.cli``: the same as the ``gearwatch`` entry point."""

from service.cli import main

main()
