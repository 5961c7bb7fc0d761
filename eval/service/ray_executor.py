"""The Ray executor of `vaic eval worker --executor ray` (optional extra `[cluster]`): a
mapper that runs a job's batch (one task per motion of an evaluation, per clip of a
retargeting job) on a Ray cluster. The toolkit must be importable on the cluster's nodes
(installed there, or the same PYTHONPATH for a local instance)."""

from __future__ import annotations

from hoidata.errors import ConfigError


def init_ray(address: str | None):
    """ray.init(address=...) once (None: a local instance); ConfigError without Ray."""
    try:
        import ray
    except ImportError:
        raise ConfigError(
            "--executor ray needs the optional extra: pip install 'vaic[cluster]'"
        ) from None
    if not ray.is_initialized():
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False,
                 include_dashboard=False)  # fmt: skip
    return ray


def ray_map(fn, argsets: list[tuple]) -> list:
    """[fn(*args) for args in argsets], each as one Ray task (1 CPU, no retries: the queue
    retries the job)."""
    import ray

    remote = ray.remote(num_cpus=1, max_retries=0)(fn)
    return ray.get([remote.remote(*a) for a in argsets])
