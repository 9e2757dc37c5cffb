"""Sweep backends: where chunks run. ``local`` runs them in this process one after the
other; ``ray`` runs one Ray task per chunk (a local Ray on 127.0.0.1, or a cluster at
``address``). Both call :func:`execute_chunk`, which fixes the torch thread count, so a
chunk's numbers are the same on every backend.

Each backend is ``(plan, todo chunks, **options) -> iterator of (chunk, payload)`` in
completion order; closing the iterator cancels what is still pending.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Iterator

from torchcomm.experiment import config as _config
from torchcomm.experiment import logging as _log
from torchcomm.experiment.errors import SweepError
from torchcomm.experiment.plan import Chunk, SweepPlan
from torchcomm.experiment.registry import Experiment, get_experiment

__all__ = ["BACKENDS", "BACKEND_FNS", "execute_chunk", "run_local", "run_ray", "import_ray"]

BACKENDS = ("local", "ray")


def execute_chunk(experiment: str | Experiment, config: dict, threads: int) -> dict:
    """Run one chunk (also the body of a Ray task): rebuild the config, fix the torch
    thread count, run, return the JSON-able result and its wall time."""
    import platform

    import torch

    exp = get_experiment(experiment)
    cfg = _config.from_dict(exp.config_cls, config)
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        t0 = time.perf_counter()
        res = exp.run(cfg)
        seconds = time.perf_counter() - t0
    finally:
        torch.set_num_threads(old)
    result = json.loads(json.dumps(_log.to_jsonable(res.to_dict()), allow_nan=False))
    return {"result": result, "seconds": seconds, "host": platform.node(), "pid": os.getpid()}



def run_local(plan: SweepPlan, todo: list, **_) -> Iterator:
    for c in todo:
        yield c, execute_chunk(plan.experiment.name, _config.to_dict(c.config), plan.threads)


def import_ray(local: bool):
    """Import Ray; for a local Ray first set ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` (with it
    off, Ray binds its services to 127.0.0.1; Ray reads it at import). No private Ray API:
    if Ray was imported earlier without the variable, a warning says so instead."""
    if local:
        late = "ray" in sys.modules and os.environ.get("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER") is None
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        if late:
            warnings.warn("ray was imported before RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 was set: the local Ray may "
                          "listen beyond 127.0.0.1; set the variable before importing ray", RuntimeWarning,
                          stacklevel=2)
    try:
        import ray
    except ImportError:
        raise SweepError("backend 'ray' needs Ray: pip install -e '.[ray]'") from None
    return ray


def _ray_temp_dir(out: Path) -> tuple:
    # Ray puts unix sockets under <temp>/session_<date>_<pid>/sockets/ (~70 more characters);
    # AF_UNIX paths stop at 107 bytes, so a deep run folder falls back to a short /tmp folder.
    want = (out / ".ray").resolve()
    if len(str(want)) <= 36:
        want.mkdir(parents=True, exist_ok=True)
        return str(want), False
    return tempfile.mkdtemp(prefix="tcray-", dir="/tmp"), True


def run_ray(plan: SweepPlan, todo: list, *, out: Path, address: str | None, num_cpus: int,
             gpus_per_chunk: float | None, log, **_) -> Iterator:
    ray = import_ray(local=address is None)

    def gpus(c: Chunk) -> float:
        if gpus_per_chunk is not None:
            return float(gpus_per_chunk)
        return 1.0 if str(getattr(c.config, "device", "cpu")).startswith("cuda") else 0.0

    owned, tmp = False, None
    if not ray.is_initialized():
        if address is None:
            tmp, _ = _ray_temp_dir(out)
            log(f"starting a local Ray on 127.0.0.1 ({num_cpus} CPUs, temp {tmp})")
            ray.init(address="local", num_cpus=num_cpus, include_dashboard=False, _node_ip_address="127.0.0.1",
                     _temp_dir=tmp, object_store_memory=200 * 1024 ** 2, log_to_driver=False,
                     configure_logging=False)
        else:
            log(f"connecting to the Ray cluster at {address}")
            ray.init(address=address, log_to_driver=False, configure_logging=False)
        owned = True
    refs = {}
    try:
        have = ray.cluster_resources().get("GPU", 0.0)
        need = max((gpus(c) for c in todo), default=0.0)
        if need > have:  # such a task would wait for a GPU forever
            dev = next(getattr(c.config, "device", "cpu") for c in todo if gpus(c) == need)
            raise SweepError(f"device {dev!r}: each chunk asks for {need:g} GPU but the Ray cluster has {have:g}")
        task = ray.remote(execute_chunk)
        # the Experiment itself travels (its functions by reference), so experiments registered
        # at run time in an importable module work on workers that never registered them
        refs = {task.options(num_cpus=1, num_gpus=gpus(c), max_retries=0).remote(
            plan.experiment, _config.to_dict(c.config), plan.threads): c for c in todo}
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            for r in ready:
                c = refs.pop(r)
                yield c, ray.get(r)
    finally:
        for r in refs:
            with contextlib.suppress(Exception):
                ray.cancel(r, force=True)
        if owned:
            ray.shutdown()
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


BACKEND_FNS = {"local": run_local, "ray": run_ray}
