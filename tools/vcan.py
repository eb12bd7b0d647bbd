"""``hil vcan up|down [NAME ...]``: create or remove virtual SocketCAN interfaces.

up creates each interface, sets the CAN FD MTU (72) the secured contract needs and brings it
up; down removes it. Prints what was done. Needs root (sudo) or CAP_NET_ADMIN and a kernel
with the vcan module; on a kernel without SocketCAN use hil vm or hil run --in-process.
"""

from __future__ import annotations

import argparse

from hil_suspension.runtime.vcan import down, up


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("vcan", help="create or remove vcan interfaces (needs root)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("action", choices=["up", "down"], help="up: create and bring up; down: remove")
    p.add_argument("names", nargs="*", default=["vcan0"], help="interface names (default vcan0)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    done = (up if args.action == "up" else down)(args.names)
    print(f"{args.action}: {', '.join(done) if done else 'nothing to do'}")
    return 0
