"""mocaplabel: per-frame labelling of optical motion-capture marker clouds.

The core is pure computation on numpy arrays; files, databases and transports stay at the edges.
"""

__version__ = "0.1.0"
