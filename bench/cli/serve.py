"""``bench serve``: the read-only web dashboard over a runs directory (docs/serve.md)."""

from __future__ import annotations

import math
import os
import signal
from pathlib import Path

from bench.cli.common import EXIT_OK, add_command, add_runs_directory, console, number, runs_directory
from bench.core.errors import Argument, InputError
from bench.serve.access import is_loopback

# Lazy imports (start-up time): each command imports what it runs inside its function, so `bench --help`
# and every command load only what they use (`bench --help` takes about 2 s; importing every layer, 11 s).

TOKEN_ENV = "BENCH_SERVE_TOKEN"
MIN_TOKEN_BITS = 128
TOKEN_RULE = (
    f"a token of at least {MIN_TOKEN_BITS} bits without spaces, estimated as its length times log2 of the "
    "number of different characters in it (for example the 43 characters of "
    "`python3 -c 'import secrets; print(secrets.token_urlsafe())'`, 256 bits)"
)
DEFAULT_PORT = 8765
TOKEN_FILE_LIMIT = 1024  # bytes: a token is a few dozen characters


def token_bits(token: str) -> float:
    """A generous estimate of a token's entropy: its length × log2 of how many different characters it
    uses (a guessing attacker's alphabet). 16 times the same letter is 0 bits; 43 characters of
    ``secrets.token_urlsafe()`` about 210."""
    return len(token) * math.log2(len(set(token))) if token else 0.0


def access_token(token_file: str | None) -> str | None:
    """The access token from ``--token-file`` or $BENCH_SERVE_TOKEN (None if neither); a weak one is refused."""
    if token_file:
        from bench.core.inputs import decode_utf8, read_bounded

        where = token_file
        try:  # a regular file, read bounded: /dev/zero never ends, a FIFO blocks (bench/core/inputs.py, rule 1)
            text = decode_utf8(
                read_bounded(token_file, "text file holding the access token", TOKEN_FILE_LIMIT), token_file
            ).strip()
        except InputError as exc:
            raise InputError(exc.place, "--token-file", exc.found, exc.allowed, exc.message) from None
    elif os.environ.get(TOKEN_ENV):
        where, text = f"${TOKEN_ENV}", os.environ[TOKEN_ENV].strip()
    else:
        return None
    if any(c.isspace() for c in text) or token_bits(text) < MIN_TOKEN_BITS:
        raise InputError(
            where,
            "--token-file" if token_file else TOKEN_ENV,
            f"a token of {len(text)} characters, {len(set(text))} different: about {token_bits(text):.0f} bits"
            + (" (with spaces)" if any(c.isspace() for c in text) else ""),
            TOKEN_RULE,
            "access token too weak",
        )
    return text


def cmd_serve(args) -> int:
    from waitress import create_server

    from bench.serve import create_app

    runs = Path(runs_directory(args))
    if not runs.is_dir():
        raise InputError(
            str(runs),
            Argument("RUNS"),
            "not a directory" if runs.exists() else "no such directory",
            "the runs directory `bench run --runs` writes into",
        )
    for r in args.reports:
        if not Path(r).is_dir():
            raise InputError(
                r, "--reports", "not a directory", "a directory holding `bench report`/`bench diagnose` outputs"
            )
    token = access_token(args.token_file)
    if not is_loopback(args.host) and token is None:
        raise InputError(
            args.host,
            "--host",
            "a non-loopback address without an access token",
            f"127.0.0.1 (the default), or an access token in --token-file or ${TOKEN_ENV} "
            f"(at least {MIN_TOKEN_BITS} bits)",
            "refusing to open the dashboard to the network",
        )
    app = create_app(runs, args.reports, token)
    try:
        server = create_server(
            app, host=args.host, port=args.port, threads=4, ident="gyrobench", clear_untrusted_proxy_headers=True
        )
    except (
        OSError,
        ValueError,
    ) as exc:  # waitress: ValueError "Invalid host/port specified." for a name it cannot resolve
        raise InputError(
            f"{args.host}:{args.port}",
            "--host/--port",
            getattr(exc, "strerror", None) or str(exc),
            "an address of this machine and a free port (0: any free port)",
            "cannot listen",
        ) from None

    def stop(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    try:  # Ctrl-C or SIGTERM, as soon as the address is out, stop the dashboard (exit 0)
        host = server.effective_host
        url = f"http://{'[' + host + ']' if ':' in str(host) else host}:{server.effective_port}/"
        print(url, flush=True)  # alone on stdout, for scripts
        console.print(
            f"serving {runs}/ read-only at {url}"
            + (" (open it once as …/?token=TOKEN)" if token else "")
            + "; Ctrl-C stops",
            highlight=False,
        )
        server.run()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    console.print("dashboard stopped")
    return EXIT_OK


def register(sub) -> None:
    """Add ``bench serve`` to the ``bench`` parser."""
    s = add_command(
        sub,
        "serve",
        "a read-only web dashboard of the runs: progress, ETA, plots, events, reports",
        """
bench serve                                    # runs/ at http://127.0.0.1:8765/
bench serve /data/runs --reports reports/out   # with links to the reports written there
bench serve --runs /data/runs                  # the same runs directory, as the other commands take it
bench serve --host 0.0.0.0 --token-file ~/.bench-token   # for desks and phones: the token is required
""",
        description="Serve a read-only web dashboard of a runs directory: each run's status, progress and ETA, "
        "chamber and DUT temperature and table rate plots, faults, lost frames, events and report links, "
        "updated live. It opens every run store read-only and writes nothing (docs/serve.md).",
    )
    add_runs_directory(s, "RUNS", "the runs directory")
    s.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to listen on (default 127.0.0.1, this machine only); any other needs an access token",
    )
    s.add_argument(
        "--port",
        type=number("--port", 0, 65535, integer=True),
        default=DEFAULT_PORT,
        help=f"TCP port (0 to 65535; 0 picks a free one; default {DEFAULT_PORT})",
    )
    s.add_argument(
        "--token-file",
        metavar="FILE",
        help=f"file holding the access token every request must carry (or set ${TOKEN_ENV}); "
        f"at least {MIN_TOKEN_BITS} bits (e.g. 43 characters of secrets.token_urlsafe())",
    )
    s.add_argument(
        "--reports",
        action="append",
        default=[],
        metavar="DIR",
        help="directory of reports (`bench report -o`, `bench diagnose --report`) to link to their runs (repeatable)",
    )
    s.set_defaults(func=cmd_serve)
