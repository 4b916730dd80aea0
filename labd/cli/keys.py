"""`labd keys generate`: CURVE key pairs for the daemon and its clients."""

from __future__ import annotations

import argparse
import grp
import os
from pathlib import Path

from labd.api.curve import generate_key_pair, load_public_key


def register(commands: argparse._SubParsersAction) -> None:
    keys = commands.add_parser("keys", help="CURVE key pairs for the API")
    sub = keys.add_subparsers(dest="keys_command", required=True, metavar="ACTION")
    generate = sub.add_parser("generate", help="write NAME.key (public) and NAME.key_secret")
    generate.add_argument("name", help="the key's name: 'server', or the client's (e.g. 'alice')")
    generate.add_argument("--dir", type=Path, default=Path("."), help="where to write the files")
    generate.add_argument("--group", metavar="GROUP",
                          help="let GROUP read the secret file (mode 0640), e.g. 'labd' for the "
                               "server's key when root generates it")
    generate.set_defaults(handler=generate_command)


def generate_command(args: argparse.Namespace) -> int:
    public, secret = generate_key_pair(args.dir, args.name)
    if args.group is not None:
        try:
            gid = grp.getgrnam(args.group).gr_gid
        except KeyError:
            secret.unlink()
            public.unlink()
            raise ValueError(f"--group {args.group}: no such group") from None
        os.chown(secret, -1, gid)
        os.chmod(secret, 0o640)
    print(f"public key  {public.resolve()}  ({load_public_key(public).decode()})")
    print(f"secret key  {secret.resolve()}  (keep it here; never copy it)")
    print()
    print("For the daemon's own key, set api.curve.secret_key to the secret file and give the")
    print(f"public file to every client (api.curve_client.server_key = \".../{public.name}\").")
    print("For a client's key, set api.curve_client.secret_key to the secret file on the client")
    print(f"and copy {public.name} into the daemon's api.curve.control_keys_dir (may queue and")
    print("move the robot) or api.curve.readonly_keys_dir (status, lists and previews only).")
    return 0
