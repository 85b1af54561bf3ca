"""``gearwatch db ...``: the service's database, and the migrated session factory that every
command working on it opens."""

from __future__ import annotations

import typer
from sqlalchemy.orm import Session, sessionmaker

from service.cli.common import cli_errors, out

db_app = typer.Typer(help="The service's database.", no_args_is_help=True)


def migrated_sessions() -> sessionmaker[Session]:
    """Sessions on the database of the settings, migrated to the current schema first."""
    from db.migrate import upgrade

    from service.records.documents import service_sessions
    from service.settings import Settings

    settings = Settings()
    upgrade(settings.database)
    return service_sessions(settings)


@db_app.command("upgrade")
@cli_errors
def db_upgrade() -> None:
    """Create the database or migrate it to the current schema."""
    from db.migrate import upgrade

    from service.settings import Settings

    url = Settings().database
    upgrade(url)
    out.print(f"database at {url} is up to date")
