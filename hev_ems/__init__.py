"""hev_ems: fuel-optimal energy management of parallel hybrid electric vehicles (TB-LP)."""

__version__ = '0.1.0'
