import os

os.environ.setdefault("RL_WARNINGS", "False")  # TorchRL's "no target updater" warnings
