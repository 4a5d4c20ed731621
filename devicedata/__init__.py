"""Device description files shared by the drivers and the fakes, as package data.

``drivers`` and ``fakes`` may not import each other (docs/architecture.md §2), yet both need
the same CANopen object dictionaries: the driver's RemoteNode and the emulator's LocalNode
are built from one EDS per profile. The files live here, once, and both sides read them by
path: ``<the directory holding drivers/ and fakes/>/devicedata/eds`` (no import, so an
editable install made before this package existed finds them as well). This package imports
nothing of the project (an import-linter contract checks it).

The EDS files are package data (pyproject's ``[tool.setuptools.package-data]``), so a regular
install puts them in site-packages beside ``drivers`` and ``fakes``, and an editable install
reads them in the source tree; either way the same relative path finds them.
"""
from __future__ import annotations

from pathlib import Path

EDS_DIR = Path(__file__).resolve().parent / "eds"
CIA402_EDS = EDS_DIR / "cia402_drive.eds"      # a CiA 402 stepper drive (profile position, homing)
CIA406_EDS = EDS_DIR / "cia406_encoder.eds"    # a CiA 406 absolute multi-turn encoder
