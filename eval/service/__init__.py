"""The results service: a jobs queue and results store on SQLite (WAL) or PostgreSQL
(`db`, `queue`), its HTTP API (`app`, FastAPI), job specs and their execution (`jobs`), and
the worker that drains the queue (`worker`). See docs/service.md."""
