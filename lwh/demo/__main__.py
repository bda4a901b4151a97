"""``python -m lwh.demo`` (``make demo``)."""

from lwh.demo import main

raise SystemExit(main())
