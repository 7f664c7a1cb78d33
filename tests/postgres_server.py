"""A throwaway PostgreSQL server for the tests: initdb + pg_ctl in a temporary directory,
trust logins on 127.0.0.1 and a unix socket there, no fsync (its data dies with it).

Used by tests/conftest.py (the ``postgres_url`` fixture) and by .ci/run, which starts one
for the whole run::

    url=$(python tests/postgres_server.py start DIR)   # prints the superuser's URL
    python tests/postgres_server.py stop DIR

As root the server runs as the ``postgres`` user (initdb refuses root). The role
``PASSWORD_ROLE`` must log in over TCP with a password (scram-sha-256): the test of a wrong
password needs a login that trust does not wave through."""

from __future__ import annotations

import glob
import os
import pwd
import shlex
import shutil
import socket
import subprocess
import sys
from pathlib import Path

PASSWORD_ROLE = "fdi_password_test"


def binaries() -> Path | None:
    """The directory of initdb and pg_ctl: PATH first, then the newest
    /usr/lib/postgresql/*/bin (Debian keeps them off PATH); None if neither has them."""
    found = shutil.which("initdb"), shutil.which("pg_ctl")
    if all(found) and Path(found[0]).parent == Path(found[1]).parent:
        return Path(found[0]).parent
    candidates = [Path(p) for p in glob.glob("/usr/lib/postgresql/*/bin")
                  if (Path(p) / "initdb").is_file() and (Path(p) / "pg_ctl").is_file()]
    candidates.sort(key=lambda p: int(p.parent.name) if p.parent.name.isdigit() else 0)
    return candidates[-1] if candidates else None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def as_server_user(argv: list[str], **kwargs) -> subprocess.CompletedProcess:
    """Run ``argv`` as the postgres user when we are root, else as ourselves."""
    if os.geteuid() == 0:
        argv = ["su", "postgres", "-s", "/bin/sh", "-c", shlex.join(argv)]
    return subprocess.run(argv, check=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kwargs)


def start(directory: Path) -> str:
    """Start a server with its data in ``directory`` (empty or missing; its parent must be
    reachable by the postgres user, e.g. /tmp); the URL of its superuser."""
    bin_dir = binaries()
    if bin_dir is None:
        raise RuntimeError("no PostgreSQL server installed (initdb, pg_ctl not in PATH nor in "
                           "/usr/lib/postgresql/*/bin)")
    directory.mkdir(parents=True, exist_ok=True)
    if os.geteuid() == 0:
        user = pwd.getpwnam("postgres")
        os.chown(directory, user.pw_uid, user.pw_gid)
    directory.chmod(0o700)
    data, port = directory / "data", free_port()
    as_server_user([str(bin_dir / "initdb"), "-D", str(data), "-U", "postgres", "-A", "trust", "-E", "UTF8",
                    "--no-sync", "--no-instructions"])
    hba = data / "pg_hba.conf"
    hba.write_text(f"host all {PASSWORD_ROLE} 127.0.0.1/32 scram-sha-256\n" + hba.read_text())  # first match wins
    options = (f"-k {directory} -c listen_addresses=127.0.0.1 -p {port} -c fsync=off -c synchronous_commit=off "
               f"-c full_page_writes=off -c max_connections=100")
    as_server_user([str(bin_dir / "pg_ctl"), "-D", str(data), "-l", str(directory / "server.log"), "-w", "-s",
                    "-o", options, "start"])
    (directory / "port").write_text(str(port))
    return f"postgresql+psycopg://postgres@127.0.0.1:{port}/postgres"


def admin_connection(url: str):
    """An autocommit psycopg connection to the database of SQLAlchemy ``url``."""
    import psycopg
    from sqlalchemy.engine import make_url

    u = make_url(url)
    return psycopg.connect(host=u.host or u.query.get("host"), port=u.port, user=u.username,
                           password=u.password, dbname=u.database or "postgres", autocommit=True)


def stop(directory: Path) -> None:
    """Stop the server of ``directory`` (if it runs) and delete the directory."""
    bin_dir = binaries()
    if bin_dir is not None and (directory / "data" / "postmaster.pid").exists():
        as_server_user([str(bin_dir / "pg_ctl"), "-D", str(directory / "data"), "-m", "immediate", "-w", "-s",
                        "stop"])
    shutil.rmtree(directory, ignore_errors=True)


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] not in ("start", "stop"):
        sys.exit("usage: python tests/postgres_server.py start|stop DIR")
    try:
        if sys.argv[1] == "start":
            print(start(Path(sys.argv[2]).resolve()))
        else:
            stop(Path(sys.argv[2]).resolve())
    except (RuntimeError, subprocess.CalledProcessError) as err:
        sys.exit(f"postgres_server: {err}{': ' + err.output.strip() if getattr(err, 'output', None) else ''}")
