"""Allow ``python -m fcls_cli``."""

from fcls_cli.cli import entry

entry()
