"""Friction compensators, one module per family, all behind one interface (``base``)."""

from fcls_cli.compensators.adaptive import (
    CoulombCompensator,
    LuGre1Compensator,
    LuGre4Compensator,
    LuGre4RobustCompensator,
)
from fcls_cli.compensators.base import Compensator
from fcls_cli.compensators.learning import LfffcCompensator, LfffcTwoCompensator
from fcls_cli.compensators.model import FixedCompensator
from fcls_cli.compensators.none import NoCompensator

COMPENSATORS: dict[str, type[Compensator]] = {
    c.name: c
    for c in (NoCompensator, FixedCompensator, CoulombCompensator, LuGre1Compensator,
              LuGre4Compensator, LuGre4RobustCompensator, LfffcCompensator, LfffcTwoCompensator)
}

__all__ = ["COMPENSATORS", "Compensator"]
