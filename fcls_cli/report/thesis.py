"""The thesis's results (spec results.md), keyed by the labels `make thesis` uses."""

SIMULATION = {
    "none": "a clear reversal bump (Figure 3-4)",
    "coulomb": "a_hat ≈ 0.018 V; overcompensated bump of about the same size",
    "coulomb-lim1000": "factor 6; a_hat ≈ 0.0137 V; overcompensates a little",
    "coulomb-lim10": "factor 6; sticks a little",
    "lugre1": "the bump disappears",
    "lugre4": "the bump disappears (continuous-time 20-sim)",
    "lugre4-20kHz": "the bump disappears (continuous-time 20-sim)",
    "lugre4-zero": "settles elsewhere (local minimum); error still small",
}

RIG = {
    "none": "a clear reversal bump (Figure 4-3)",
    "lfffc": "factor 9",
    "lfffc2": "factor 3 (10 in Spreeuwers 1999, turn margin 8)",
    "coulomb-all": "factor 7; a_hat ≈ 0.011 with the margin",
    "lugre1": "factor 3 (forward-Euler LuGre at 1 kHz)",
    "lugre1-naive": "factor 3 (forward-Euler LuGre at 1 kHz)",
    "lugre4": "factor 1: relay chatters, parameters drift",
}

TABLES = {"simulation": SIMULATION, "rig": RIG}
