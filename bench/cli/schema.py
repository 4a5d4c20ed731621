"""``bench schema scene|rig|profile|calibration``: the JSON Schema of a file kind, for editors.

The schema is generated from the declared models the bench validates files with
(bench.scene.scene_schema, bench.scene.rig_schema, drivers.modbus.profile_schema), so an
editor that checks and completes TOML against it (Taplo / Even Better TOML) knows every key,
type, range and choice the bench does. Checks between keys (soft limits against the encoder's
range, the Modbus profile a device names, fault kinds per protocol) are the bench's own:
`bench plan` still has the last word.
"""
from __future__ import annotations

KINDS = ("scene", "rig", "profile", "calibration")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "schema", help="print the JSON Schema of a scene, rig, Modbus profile or calibration "
                       "file (for editors)")
    p.add_argument("kind", metavar="KIND", choices=KINDS,
                   help="scene | rig | profile | calibration")
    p.set_defaults(func=handle)


def model_of(kind: str):
    """The declared model of a file kind."""
    if kind == "scene":
        from bench.scene.scene_schema import SceneModel
        return SceneModel
    if kind == "rig":
        from bench.scene.rig_schema import RigModel
        return RigModel
    if kind == "calibration":
        from bench.scene.scene_schema import CalibrationModel
        return CalibrationModel
    from drivers.modbus.profile_schema import ProfileModel
    return ProfileModel


def json_schema(kind: str) -> dict:
    """The JSON Schema (draft 2020-12) of a file kind, with its ``$schema`` and ``title``."""
    schema = model_of(kind).model_json_schema()
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **schema}


def handle(args) -> int:
    import json

    print(json.dumps(json_schema(args.kind), indent=2))
    return 0
