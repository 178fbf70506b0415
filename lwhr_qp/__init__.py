"""lwhr_qp: balance control of a legged-wheel hybrid robot by regulating its ground reaction forces."""

__version__ = "0.1.0"
