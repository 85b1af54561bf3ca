"""``gearwatch keys ...``: the service's API keys (create, list, revoke)."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.table import Table

from service.cli.common import JsonOpt, cli_errors, emit_json, out
from service.cli.database import migrated_sessions

keys_app = typer.Typer(help="API keys of the service.", no_args_is_help=True)


@keys_app.command("create")
@cli_errors
def keys_create(name: Annotated[str, typer.Option("--name", help="A name for the key.")],
                scope: Annotated[str, typer.Option("--scope", help="read, write or admin.")],
                path: Annotated[str, typer.Option("--path", help="The subtree the scope holds on, e.g. 'plant-a/' "
                                                                 "(default: the whole tree).")] = "",
                as_json: JsonOpt = False) -> None:
    """Create an API key; it is printed once and stored hashed."""
    from service.access.keys import create_key, get_key

    with migrated_sessions()() as session:
        key = create_key(session, name, scope, path)
        info = get_key(session, name)
    if as_json:
        emit_json({"key": key, "id": info.id, "name": name, "scope": scope, "path": info.path})
    else:
        out.print(key, markup=False, highlight=False)


@keys_app.command("list")
@cli_errors
def keys_list(as_json: JsonOpt = False) -> None:
    """The API keys (names, scopes, dates; never the keys)."""
    from service.access.keys import list_keys

    with migrated_sessions()() as session:
        keys = list_keys(session)
    rows = [{"id": k.id, "name": k.name, "scope": k.scope, "path": k.path, "created_at": k.created_at.isoformat(),
             "revoked_at": k.revoked_at.isoformat() if k.revoked_at else None} for k in keys]
    if as_json:
        emit_json({"data": rows, "count": len(rows)})
        return
    table = Table(title="API keys")
    for col in ("name", "scope", "path", "created", "revoked"):
        table.add_column(col)
    for r in rows:
        table.add_row(r["name"], r["scope"], r["path"] or "(all)", r["created_at"], r["revoked_at"] or "-")
    out.print(table)


@keys_app.command("revoke")
@cli_errors
def keys_revoke(name: Annotated[str, typer.Argument(help="Name of the key to revoke.")]) -> None:
    """Revoke an API key."""
    from service.access.keys import revoke_key

    with migrated_sessions()() as session:
        revoke_key(session, name)
    out.print(f"revoked {name}")
