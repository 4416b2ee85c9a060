"""One object per equal arguments, for the functions whose identity JAX caches on.

JAX keys its traces and compiled programs on a function's identity: a model or a batched
estimator built anew for every `setup` is traced and compiled anew too, even when it is the
same computation. `shared(build, *args)` returns the object `build(*args)` built the first
time for equal (hashable) arguments; unhashable arguments (a callable object without a hash)
get a fresh one, as before.
"""

import functools


def shared(build, *args):
    """`build(*args)`, the same object for equal arguments (`build` and `args` hashable)."""
    try:
        return _cached(build, args)
    except TypeError:
        return build(*args)


@functools.lru_cache(maxsize=128)
def _cached(build, args):
    return build(*args)
