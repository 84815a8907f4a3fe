"""Foxglove well-known schemas (JSON encoding) for the channels an export adds.

Foxglove picks its built-in panels by schema *name* (``foxglove.Log`` for the Log panel,
``foxglove.SceneUpdate`` for the 3D panel), so the names and field names below follow
Foxglove's published JSON schemas (github.com/foxglove/schemas, ``schemas/jsonschema``)
exactly. Times and durations are ``{"sec", "nsec"}`` objects, not ROS's ``nanosec``.
"""

from __future__ import annotations

import json
from typing import Any

# Topics the product adds to an exported recording.
TSC_SEGMENTS_TOPIC = "/tsc/segments"
TSC_TRANSITIONS_TOPIC = "/tsc/transitions"

LOG_SCHEMA_NAME = "foxglove.Log"
SCENE_UPDATE_SCHEMA_NAME = "foxglove.SceneUpdate"

# foxglove.LogLevel
LOG_LEVEL_UNKNOWN, LOG_LEVEL_DEBUG, LOG_LEVEL_INFO = 0, 1, 2
LOG_LEVEL_WARNING, LOG_LEVEL_ERROR, LOG_LEVEL_FATAL = 3, 4, 5

LOG_FIELDS: tuple[str, ...] = ("timestamp", "level", "message", "name", "file", "line")
SCENE_UPDATE_FIELDS: tuple[str, ...] = ("deletions", "entities")
SCENE_ENTITY_FIELDS: tuple[str, ...] = (
    "timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata",
    "arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models",
)


def _time(description: str) -> dict[str, Any]:
    return {
        "type": "object",
        "title": "time",
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
        },
        "description": description,
    }


def _duration(description: str) -> dict[str, Any]:
    return {
        "type": "object",
        "title": "duration",
        "properties": {
            "sec": {"type": "integer"},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
        },
        "description": description,
    }


def _num(description: str) -> dict[str, Any]:
    return {"type": "number", "description": description}


def _vector3(description: str) -> dict[str, Any]:
    return {
        "title": "foxglove.Vector3",
        "description": description,
        "type": "object",
        "properties": {k: _num(f"{k} coordinate length") for k in "xyz"},
    }


def _point3() -> dict[str, Any]:
    return {
        "title": "foxglove.Point3",
        "description": "A point representing a position in 3D space",
        "type": "object",
        "properties": {k: _num(f"{k} coordinate position") for k in "xyz"},
    }


def _quaternion() -> dict[str, Any]:
    return {
        "title": "foxglove.Quaternion",
        "description": "Quaternion denoting orientation in 3D space",
        "type": "object",
        "properties": {k: _num(f"{k} value") for k in "xyzw"},
    }


def _pose(description: str) -> dict[str, Any]:
    return {
        "title": "foxglove.Pose",
        "description": description,
        "type": "object",
        "properties": {
            "position": _vector3("Point denoting position in 3D space"),
            "orientation": _quaternion(),
        },
    }


def _color(description: str) -> dict[str, Any]:
    names = {"r": "Red", "g": "Green", "b": "Blue", "a": "Alpha"}
    return {
        "title": "foxglove.Color",
        "description": description,
        "type": "object",
        "properties": {k: _num(f"{v} value between 0 and 1") for k, v in names.items()},
    }


def _array(items: dict[str, Any], description: str) -> dict[str, Any]:
    return {"type": "array", "items": items, "description": description}


def _indices() -> dict[str, Any]:
    return _array({"type": "integer", "minimum": 0}, "Indices into the `points` and `colors`")


def _primitive(title: str, description: str, props: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "description": description, "type": "object", "properties": props}


def _shape_primitives() -> dict[str, dict[str, Any]]:
    """The solid primitives of a scene entity: arrows, cubes, spheres, cylinders."""
    arrow = _primitive("foxglove.ArrowPrimitive", "A primitive representing an arrow", {
        "pose": _pose("Position of the arrow's tail and orientation of the arrow"),
        "shaft_length": _num("Length of the arrow shaft"),
        "shaft_diameter": _num("Diameter of the arrow shaft"),
        "head_length": _num("Length of the arrow head"),
        "head_diameter": _num("Diameter of the arrow head"),
        "color": _color("Color of the arrow"),
    })
    cube = _primitive("foxglove.CubePrimitive", "A primitive representing a cube", {
        "pose": _pose("Position of the center of the cube and orientation of the cube"),
        "size": _vector3("Size of the cube along each axis"),
        "color": _color("Color of the cube"),
    })
    sphere = _primitive(
        "foxglove.SpherePrimitive", "A primitive representing a sphere or ellipsoid", {
            "pose": _pose("Position of the center of the sphere and orientation of the sphere"),
            "size": _vector3("Size (diameter) of the sphere along each axis"),
            "color": _color("Color of the sphere"),
        })
    cylinder = _primitive("foxglove.CylinderPrimitive", "A primitive representing a cylinder", {
        "pose": _pose("Position of the center of the cylinder and orientation of the cylinder"),
        "size": _vector3("Size of the cylinder's bounding box"),
        "bottom_scale": _num("0-1, ratio of the diameter of the cylinder's bottom face"),
        "top_scale": _num("0-1, ratio of the diameter of the cylinder's top face"),
        "color": _color("Color of the cylinder"),
    })
    return {"arrow": arrow, "cube": cube, "sphere": sphere, "cylinder": cylinder}


def _drawn_primitives() -> dict[str, dict[str, Any]]:
    """The other primitives of a scene entity: lines, triangles, texts, models."""
    line_type = {
        "title": "foxglove.LineType",
        "description": "Drawing primitive to use for lines",
        "oneOf": [
            {"title": "LINE_STRIP", "const": 0},
            {"title": "LINE_LOOP", "const": 1},
            {"title": "LINE_LIST", "const": 2},
        ],
    }
    line = _primitive("foxglove.LinePrimitive", "A series of points connected by lines", {
        "type": line_type,
        "pose": _pose("Origin of lines relative to reference frame"),
        "thickness": _num("Line thickness"),
        "scale_invariant": {"type": "boolean", "description": "Thickness in screen pixels"},
        "points": _array(_point3(), "Points along the line"),
        "color": _color("Solid color to use for the whole line"),
        "colors": _array(_color("A color in RGBA format"), "Per-point colors"),
        "indices": _indices(),
    })
    triangles = _primitive("foxglove.TriangleListPrimitive", "A set of triangles", {
        "pose": _pose("Origin of triangles relative to reference frame"),
        "points": _array(_point3(), "Vertices to use for triangles"),
        "color": _color("Solid color to use for the whole shape"),
        "colors": _array(_color("A color in RGBA format"), "Per-vertex colors"),
        "indices": _indices(),
    })
    text = _primitive("foxglove.TextPrimitive", "A primitive representing a text label", {
        "pose": _pose("Position of the center of the text box and orientation of the text"),
        "billboard": {"type": "boolean", "description": "Always face the camera"},
        "font_size": _num("Font size (height of one line of text)"),
        "scale_invariant": {"type": "boolean", "description": "Font size in screen pixels"},
        "color": _color("Color of the text"),
        "text": {"type": "string", "description": "Text"},
    })
    model = _primitive("foxglove.ModelPrimitive", "A 3D model file", {
        "pose": _pose("Origin of model relative to reference frame"),
        "scale": _vector3("Scale factor to apply to the model along each axis"),
        "color": _color("Solid color to use for the whole model if `override_color` is true."),
        "override_color": {"type": "boolean", "description": "Use `color`"},
        "url": {"type": "string", "description": "URL pointing to model file"},
        "media_type": {"type": "string", "description": "Media type of embedded model"},
        "data": {"type": "string", "contentEncoding": "base64", "description": "Embedded model"},
    })
    return {"line": line, "triangles": triangles, "text": text, "model": model}


def _scene_entity() -> dict[str, Any]:
    p = {**_shape_primitives(), **_drawn_primitives()}
    key_value = _primitive("foxglove.KeyValuePair", "A key with its associated value", {
        "key": {"type": "string", "description": "Key"},
        "value": {"type": "string", "description": "Value"},
    })
    return _primitive("foxglove.SceneEntity", "A visual element in a 3D scene", {
        "timestamp": _time("Timestamp of the entity"),
        "frame_id": {"type": "string", "description": "Frame of reference"},
        "id": {"type": "string", "description": "Identifier for the entity"},
        "lifetime": _duration("Length of time (relative to `timestamp`) after which the entity "
                              "should be automatically removed. Zero: remain visible."),
        "frame_locked": {"type": "boolean", "description": "Follow the frame `frame_id`"},
        "metadata": _array(key_value, "Additional user-provided metadata"),
        "arrows": _array(p["arrow"], "Arrow primitives"),
        "cubes": _array(p["cube"], "Cube primitives"),
        "spheres": _array(p["sphere"], "Sphere primitives"),
        "cylinders": _array(p["cylinder"], "Cylinder primitives"),
        "lines": _array(p["line"], "Line primitives"),
        "triangles": _array(p["triangles"], "Triangle list primitives"),
        "texts": _array(p["text"], "Text primitives"),
        "models": _array(p["model"], "Model primitives"),
    })


LOG_JSON_SCHEMA: dict[str, Any] = {
    "title": LOG_SCHEMA_NAME,
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": _time("Timestamp of log message"),
        "level": {
            "title": "foxglove.LogLevel",
            "description": "Log level",
            "oneOf": [
                {"title": "UNKNOWN", "const": LOG_LEVEL_UNKNOWN},
                {"title": "DEBUG", "const": LOG_LEVEL_DEBUG},
                {"title": "INFO", "const": LOG_LEVEL_INFO},
                {"title": "WARNING", "const": LOG_LEVEL_WARNING},
                {"title": "ERROR", "const": LOG_LEVEL_ERROR},
                {"title": "FATAL", "const": LOG_LEVEL_FATAL},
            ],
        },
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
}

SCENE_UPDATE_JSON_SCHEMA: dict[str, Any] = {
    "title": SCENE_UPDATE_SCHEMA_NAME,
    "description": "An update to the entities displayed in a 3D scene",
    "type": "object",
    "properties": {
        "deletions": _array(
            _primitive("foxglove.SceneEntityDeletion", "Command to remove entities", {
                "timestamp": _time("Only matching entities earlier than this are deleted."),
                "type": {
                    "title": "foxglove.SceneEntityDeletionType",
                    "description": "Type of deletion action to perform",
                    "oneOf": [
                        {"title": "MATCHING_ID", "const": 0},
                        {"title": "ALL", "const": 1},
                    ],
                },
                "id": {"type": "string", "description": "Identifier (type MATCHING_ID)"},
            }),
            "Scene entities to delete",
        ),
        "entities": _array(_scene_entity(), "Scene entities to add or replace"),
    },
}


def schema_bytes(schema: dict[str, Any]) -> bytes:
    """The schema as stored in an MCAP Schema record (encoding ``jsonschema``)."""
    return json.dumps(schema, separators=(",", ":")).encode()


def stamp(t_ns: int) -> dict[str, int]:
    """A Foxglove ``time``/``duration`` object from nanoseconds."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}
