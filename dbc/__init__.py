"""The bus contract: ``abs.dbc`` is the one place frames, signals, scaling and cycle times live."""

from pathlib import Path

DBC_PATH = Path(__file__).with_name("abs.dbc")
