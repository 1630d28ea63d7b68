"""Allow ``python -m fcls_cli``."""

from fcls_cli.launch import entry

entry()
