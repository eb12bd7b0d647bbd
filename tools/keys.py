"""``hil keys new PATH``: create a SecOC key file (AUTOSAR Secure Onboard Communication).

The file holds a random AES-128 key as 32 hex digits, mode 0600; an existing file is never
overwritten. hil run, hil plant and hil ecu take it with --key and refuse a key file that group
or others may read or write (fix with chmod 600 PATH). Keep the key out of version control:
anyone with it can forge authenticated frames.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from hil_suspension.dbc.secoc import generate_key_file


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("keys", help="SecOC key files (hil keys new PATH)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    ksub = p.add_subparsers(dest="keys_command", metavar="ACTION", help="new: create a key file")
    ksub.required = True
    new = ksub.add_parser("new", help="write a new random AES-128 key file (mode 0600, never overwrites)",
                          description="Write a new random AES-128 key to PATH (mode 0600) and print PATH.")
    new.add_argument("path", type=Path, metavar="PATH", help="key file to create (must not exist)")
    new.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    print(generate_key_file(args.path))
    return 0
