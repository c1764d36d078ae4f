"""The ``rsds`` command line.

    rsds up [--detach] [SERVICE ...]   run the compose.yaml services under supervisor
    rsds status | down | logs SERVICE  manage that local stack
    rsds serve SERVICE [ARGS]          run one service in the foreground (what supervisor runs)
    rsds health SERVICE                exit 0 if the service is alive on Zenoh
    rsds skills | query SKILL X...     talk to the skill server
    rsds demo                          the main job on its embedded default
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import time

# `rsds serve NAME` -> module with main(argv); imported only when chosen (torch and PyBullet
# are slow to import).
SERVICES = {
    "skill-server": "services.skill_server.server",
    "sim": "services.sim.service",
    "trainer": "services.trainer.service",
    "router": "services.router",  # a cell host's Zenoh router (docs/services.md "Cells")
}

# Further subcommands living in other modules: name -> (module, help).
EXTENSIONS = {
    "demo": ("apps.demo", "run the main job: the stack, a skill execution, a goal shift, a push"),
    "eval": ("apps.eval", "reproduce the paper's studies (rsds eval lasa ...)"),
    "train": ("apps.train", "train a skill from a demonstration file or lasa:<shape>"),
    "teach": ("apps.teach", "record demonstrations by hand guiding the simulated robot"),
    "stats": ("apps.stats", "the services' telemetry, live, one line per service"),
    "dashboard": ("apps.dashboard", "a live browser dashboard of the cell (viser)"),
}


def _stack(args):
    from services.launcher import Stack

    return Stack(root=args.root)


def cmd_up(args) -> int:
    stack = _stack(args)
    code = stack.up(detach=args.detach, services=args.services or None)
    if args.detach:
        print(f"stack up under {stack.root} (logs in {stack.log_dir}); `rsds down` stops it")
    return code


def cmd_down(args) -> int:
    stack = _stack(args)
    print("stopped" if stack.down() else "nothing running")
    return 0


def cmd_status(args) -> int:
    stack = _stack(args)
    if not stack.is_running():
        print("not running")
        return 3
    for p in stack.processes():
        print(f"{p['name']:<16} {p['statename']:<10} pid {p['pid']:<8} {p['description']}")
    return 0


def cmd_logs(args) -> int:
    path = _stack(args).log_path(args.service)
    if not path.exists():
        print(f"no log yet at {path}", file=sys.stderr)
        return 1
    with path.open("rb") as f:
        lines = f.readlines()[-args.lines:]
        sys.stdout.write(b"".join(lines).decode("utf-8", "replace"))
        while args.follow:
            chunk = f.readline()
            if chunk:
                sys.stdout.write(chunk.decode("utf-8", "replace"))
                sys.stdout.flush()
            else:
                time.sleep(0.2)
    return 0


def cmd_serve(args) -> int:
    return importlib.import_module(SERVICES[args.service]).main(args.args)


def cmd_health(args) -> int:
    from clients import ServiceUnavailable, SkillClient

    try:
        with SkillClient(timeout=args.timeout) as client:
            client.wait_for(args.service, timeout=args.timeout)
    except ServiceUnavailable as exc:
        print(exc, file=sys.stderr)
        return 1
    print(f"{args.service} alive")
    return 0


def cmd_skills(args) -> int:
    from clients import SkillClient

    with SkillClient(timeout=args.timeout) as client:
        client.wait_for(timeout=args.timeout)
        for s in client.skills():
            print(f"{s.name:<24} v{s.model_version:<5} {s.manifold}")
    return 0


def cmd_query(args) -> int:
    from clients import SkillClient

    with SkillClient(timeout=args.timeout) as client:
        client.wait_for(timeout=args.timeout)
        reply = client.velocity_with_version(args.skill, [float(v) for v in args.x])
    print(json.dumps({"skill": args.skill, "model_version": reply.model_version,
                      "xdot": reply.xdot.tolist()}))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rsds", description="RSDS robot skill server over Zenoh")
    parser.add_argument("--root", default=None,
                        help="stack state folder (default: $RSDS_HOME or the current folder)")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("up", help="run the services of compose.yaml under supervisor")
    p.add_argument("--detach", "-d", action="store_true", help="run in the background")
    p.add_argument("services", nargs="*", help="a subset of services (default: all)")
    p.set_defaults(func=cmd_up)
    sub.add_parser("down", help="stop the local stack").set_defaults(func=cmd_down)
    sub.add_parser("status", help="state of the local stack").set_defaults(func=cmd_status)
    p = sub.add_parser("logs", help="show a service's log")
    p.add_argument("service")
    p.add_argument("-n", "--lines", type=int, default=50)
    p.add_argument("-f", "--follow", action="store_true")
    p.set_defaults(func=cmd_logs)
    p = sub.add_parser("serve", help="run one service in the foreground")
    p.add_argument("service", choices=sorted(SERVICES))
    p.add_argument("args", nargs=argparse.REMAINDER, help="the service's own options")
    p.set_defaults(func=cmd_serve)
    p = sub.add_parser("health", help="exit 0 when a service is alive")
    p.add_argument("service", help="e.g. skill_server")
    p.add_argument("--timeout", type=float, default=5.0)
    p.set_defaults(func=cmd_health)
    p = sub.add_parser("skills", help="list the hosted skills")
    p.add_argument("--timeout", type=float, default=10.0)
    p.set_defaults(func=cmd_skills)
    p = sub.add_parser("query", help="velocity of a skill at one state")
    p.add_argument("skill")
    p.add_argument("x", nargs="+", help="the state's coordinates")
    p.add_argument("--timeout", type=float, default=10.0)
    p.set_defaults(func=cmd_query)
    for name, (module, help_text) in EXTENSIONS.items():
        p = sub.add_parser(name, help=help_text, add_help=False)
        p.add_argument("args", nargs=argparse.REMAINDER)
        p.set_defaults(func=lambda a, module=module: importlib.import_module(module).main(a.args))
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    # Extensions parse their own options (argparse's REMAINDER drops leading "--flags").
    split = 2 if argv[:1] == ["--root"] else 0
    if len(argv) > split and argv[split] in EXTENSIONS:
        if split:
            os.environ["RSDS_HOME"] = argv[1]
        module = importlib.import_module(EXTENSIONS[argv[split]][0])
        return _run(lambda: module.main(argv[split + 1:]))
    args = parser.parse_args(argv)
    return _run(lambda: args.func(args))


def _run(fn) -> int:
    try:
        return int(fn() or 0)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # one clear line for the user instead of a traceback
        from clients import RSDSError
        from services.launcher import LauncherError

        if isinstance(exc, (RSDSError, LauncherError, ValueError, FileNotFoundError)):
            print(f"rsds: error: {exc}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    raise SystemExit(main())
