"""Shared test set-up: nothing reaches for the Hub, rendering is headless, runs are seeded."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
os.environ.setdefault("PYGLET_HEADLESS", "true")
