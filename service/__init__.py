"""The retarget HTTP service (FastAPI); see the README and `service.app`.

Importing this package sets the single-thread environment of native thread pools (BLAS,
OpenMP, numba, OpenCV; `retarget.cli.options.SINGLE_THREAD_ENV`) unless the environment
already says otherwise: the service runs one job per worker, and a worker that spawned a
thread per core would oversubscribe the machine. Worker processes inherit the variables
and read them as their libraries load; in the server process, whose libraries are loaded
by then, the pools that run jobs are capped by threadpoolctl (`service.jobs`).
"""

import os

from retarget.cli.options import SINGLE_THREAD_ENV

for _name, _value in SINGLE_THREAD_ENV.items():
    os.environ.setdefault(_name, _value)
del _name, _value
