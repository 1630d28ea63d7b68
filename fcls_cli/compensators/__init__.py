"""Friction compensators, one module per family, all behind one interface (``base``)."""

from fcls_cli.compensators.base import Compensator
from fcls_cli.compensators.none import NoCompensator

COMPENSATORS: dict[str, type[Compensator]] = {c.name: c for c in (NoCompensator,)}

__all__ = ["COMPENSATORS", "Compensator"]
