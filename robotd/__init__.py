"""robotd: real-time control daemon for single-camera mobile robots on serial hardware."""

from robotd.blas import limit_blas_threads

limit_blas_threads()  # here, so it runs before anything of the daemon imports numpy

__version__ = "0.1.0"
