"""`vaic serve`: the results service (docs/service.md)."""

from __future__ import annotations

import dataclasses
from pathlib import Path


@dataclasses.dataclass(frozen=True)
class ServeCommand:
    """Serve the results service: a jobs API (submit evaluation and retargeting jobs, follow
    them, read stored aggregates) on a database that `vaic eval worker` processes drain.
    Binds 127.0.0.1 by default; any other address needs --token-file."""

    db: str = "sqlite:///vaic-results.db"
    """Database URL: sqlite:///FILE (WAL mode) or postgresql+psycopg://USER@HOST:PORT/DB."""
    host: str = "127.0.0.1"
    """Address to bind."""
    port: int = 8765
    """Port."""
    token_file: Path | None = None
    """A file holding the bearer token every request must carry (required off loopback)."""
    data_root: tuple[Path, ...] = ()
    """Folders the paths in job specs must resolve under (default: the current folder)."""


def run_serve(cmd: ServeCommand) -> int:
    from eval.service.app import ServiceConfig, serve

    cfg = ServiceConfig(
        db=cmd.db,
        host=cmd.host,
        port=cmd.port,
        token_file=None if cmd.token_file is None else str(cmd.token_file),
        data_roots=tuple(str(p) for p in (cmd.data_root or (Path.cwd(),))),
    )
    return serve(cfg)
