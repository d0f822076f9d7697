"""``python -m efem_np``: the same as the ``efem-np`` console script."""

from .cli import main

if __name__ == "__main__":
    raise SystemExit(main())
