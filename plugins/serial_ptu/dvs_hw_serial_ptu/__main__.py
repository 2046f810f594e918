"""``python -m dvs_hw_serial_ptu ptu-emulator|ptu-probe ...``."""

from .cli import main

raise SystemExit(main())
