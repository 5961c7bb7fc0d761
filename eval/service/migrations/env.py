"""Alembic environment of the results service: runs on the engine the caller passes in
(`config.attributes["engine"]`, see eval.service.db.migrate)."""

from alembic import context

from eval.service.db import Base

engine = context.config.attributes["engine"]
with engine.connect() as connection:
    context.configure(connection=connection, target_metadata=Base.metadata, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()
    connection.commit()
