"""Running independent calls as Ray tasks (``kiip collect --backend ray``,
``python -m benchmarks.pile --backend ray``): the ``--ray-address`` check, the Ray instance of a
run and the tasks of one CPU each. ``ray`` is imported only when a Ray run starts."""

import contextlib


def check_ray_address(address: str, backend: str):
    """ValueError unless ``address`` (``HOST:PORT``, ``ray://HOST:PORT`` or ``auto``) is given
    with ``--backend ray`` and something answers there: ray.init would otherwise retry for
    minutes (or, for ``auto``, fail) after the run's work has begun."""
    import socket

    if backend != "ray":
        raise ValueError(f"--ray-address {address!r}: needs --backend ray")
    if address == "auto":
        return
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"--ray-address {address!r}: expected HOST:PORT (e.g. 127.0.0.1:6379), "
                         "ray://HOST:PORT or auto")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=3.0).close()
    except OSError as e:
        raise ValueError(f"--ray-address {address!r}: no Ray cluster answers there "
                         f"({e.strerror or e})") from None


@contextlib.contextmanager
def ray_session(address: str | None, num_cpus: int):
    """Yields the ``ray`` module, connected: to the cluster at ``address``, or (None) to a
    local Ray instance of ``num_cpus`` CPUs started here. A Ray already initialised in this
    process is used as it is; only a Ray this call started is shut down at the end. Workers'
    output is not forwarded to the driver (``log_to_driver=False``)."""
    import ray

    started = False
    if not ray.is_initialized():
        kwargs = dict(address=address) if address else dict(num_cpus=num_cpus,
                                                            include_dashboard=False)
        ray.init(log_to_driver=False, **kwargs)
        started = True
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def ray_map(fn, calls, on_done) -> None:
    """Runs ``fn(*args)`` for each ``args`` of ``calls`` as one Ray task of one CPU (Ray must
    be initialised: ``ray_session``) and calls ``on_done(result)`` as each finishes, in the
    order they finish. ObjectRefs among the arguments reach ``fn`` as their values."""
    import ray

    remote = ray.remote(num_cpus=1)(fn)
    pending = [remote.remote(*args) for args in calls]
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        on_done(ray.get(ready[0]))
