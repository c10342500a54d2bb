"""``python -m torch_adaptive`` is the ``torch-adaptive`` command."""

from .cli import main

raise SystemExit(main())
