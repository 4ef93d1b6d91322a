"""FASTSim 3 as a source of vehicles and cycles and as a peer to measure against (issue 11).

Only :mod:`hev_ems.fastsim.adapter` imports fastsim (an optional extra); the fits, the vehicle
conversion and the comparison work on plain data.
"""
