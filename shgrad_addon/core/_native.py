"""The single gateway to the compiled module `shgrad_native`.

Nothing else in shgrad imports shgrad_native. This module loads it lazily
(so that importing shgrad_addon.core is cheap and works even where only the
pure-Python parts are needed), wraps each entry point and turns its errors
into the core exception family.
"""
from __future__ import annotations

import functools
import threading

from .errors import Cancelled, InvalidInputError, InvalidTypeError, NativeModuleMissing


@functools.lru_cache(maxsize=1)
def module():
    try:
        import shgrad_native
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise NativeModuleMissing(
            "the compiled module shgrad_native is not installed: run `bash scripts/setup.sh` "
            f"(or install the shgrad_native wheel) ({exc})"
        ) from exc
    return shgrad_native


def call(fn_name: str, *args, **kwargs):
    """Calls shgrad_native.<fn_name>, mapping its exceptions onto core errors."""
    mod = module()
    try:
        return getattr(mod, fn_name)(*args, **kwargs)
    except mod.Cancelled as exc:
        raise Cancelled(str(exc)) from None
    except TypeError as exc:
        raise InvalidTypeError(str(exc)) from None
    except ValueError as exc:
        raise InvalidInputError(str(exc)) from None


def call_interruptibly(fn_name: str, *args, job, **kwargs):
    """call() on a helper thread, for long native work: KeyboardInterrupt (or any exception)
    in the calling thread cancels `job` and waits for the worker to stop, so no worker
    outlives the call and outputs are never handed back half done. Returns call()'s result."""
    import threading

    result, failure = [], []

    def work():
        try:
            result.append(call(fn_name, *args, job=job, **kwargs))
        except BaseException as exc:  # re-raised in the calling thread
            failure.append(exc)

    worker = threading.Thread(target=work, name=f"shgrad-{fn_name}", daemon=True)
    worker.start()
    try:
        while worker.is_alive():
            worker.join(0.05)
    except BaseException:
        job.cancel()
        worker.join()
        raise
    if failure:
        raise failure[0]
    return result[0]


def version() -> str:
    return module().__version__


def default_isa() -> str:
    return module().default_isa()


def available_isas() -> list[str]:
    return list(module().available_isas())


def new_job():
    return module().Job()


def new_context(threads: int = 0, isa: str | None = None):
    """A shgrad_native.Context for the interp_* calls: its workers (0: one per CPU), SIMD path
    (None: the default one) and the scratch its calls reuse. One calling thread at a time
    (a call on another thread while one runs is refused); an unsupported isa is refused here."""
    return call("Context", threads=threads, isa=isa)


# The native interpolation Contexts (threads, SIMD path, scratch the calls reuse): one per
# thread and per (threads, isa) option pair, shared by every SHGrid that thread shades. Per
# thread because a Context is one calling thread's at a time (its scratch and job belong to
# the call in flight) and grids are shaded from the bake thread and the UI thread at once
# (blender/state.py); shared across grids because a light edit shades short-lived part and
# change grids, whose own Contexts would each grow their scratch afresh.
_contexts = threading.local()


def thread_context(threads=None, isa=None):
    by_opts = getattr(_contexts, "by_opts", None)
    if by_opts is None:
        by_opts = _contexts.by_opts = {}
    key = (int(threads or 0), isa)
    ctx = by_opts.get(key)
    if ctx is None:
        ctx = by_opts[key] = new_context(*key)
    return ctx
