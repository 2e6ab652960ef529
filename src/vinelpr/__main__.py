"""``python -m vinelpr`` runs the command-line interface."""

from vinelpr.cli import main

main()
