"""Unit conversions used at the edges (YAML, CSV, CLI output, plots).

Everything inside hev_ems is SI; these named constants are the only place where km/h, rpm, kWh,
litres or grams appear.
"""

KMH_PER_M_S = 3.6
"""1 m/s expressed in km/h."""

J_PER_KWH = 3.6e6
"""1 kWh expressed in joules."""

G_PER_KG = 1000.0
"""1 kg expressed in grams."""

L_PER_M3 = 1000.0
"""1 m3 expressed in litres."""

M_PER_KM = 1000.0
"""1 km expressed in metres."""

W_PER_KW = 1000.0
"""1 kW expressed in watts."""
