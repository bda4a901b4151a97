"""``python -m experiments status|adopt <preset> [overrides ...]``."""

import sys

USAGE = """usage:
  python -m experiments status <preset> [overrides ...] [--tracking-uri URI]
  python -m experiments adopt <preset> [overrides ...] [--from EXPERIMENT] [--from-export FILE]
                              [--tracking-uri URI] [--dry-run]"""


def main(argv: list[str]) -> int:
    """Dispatch the subcommand."""
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0 if argv else 2
    if argv[0] == "status":
        from experiments.status import main as status

        return status(argv[1:])
    if argv[0] == "adopt":
        from experiments.adopt import main as adopt

        return adopt(argv[1:])
    print(f"error: unknown command {argv[0]!r}\n{USAGE}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
