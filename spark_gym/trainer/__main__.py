"""``python -m spark_gym.trainer ...`` / ``torchrun --nproc-per-node N -m spark_gym.trainer ...``."""

from __future__ import annotations

from .cli import main

if __name__ == "__main__":
    main()
