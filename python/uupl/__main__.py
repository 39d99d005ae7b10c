"""``python -m uupl`` is the ``uupl`` command."""

from uupl.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
