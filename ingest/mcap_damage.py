"""What counts as damage in an MCAP file, stated once as data, and what a finished scan reports
as lost.

Which exceptions are damage (and not a bug) is :data:`DAMAGE_ERRORS`; a schema or a message
payload a decoder cannot use can raise a few more (:data:`SCHEMA_ERRORS`,
:data:`MESSAGE_ERRORS`). Every ``except`` of the scan names one of these tuples, so anything
else propagates. :func:`account_losses` writes the end-of-scan notes: messages that would not
decode, and messages the file's statistics count but the walk never found.
"""

from __future__ import annotations

import json
import struct

import zstandard
from mcap.exceptions import McapError
from mcap_ros2._vendor.rosidl_adapter.parser import InvalidSpecification, InvalidValue

from ingest.mcap_scan_result import RecordingScan

# Damage surfaces as these; anything else is a bug and propagates.
DAMAGE_ERRORS: tuple[type[BaseException], ...] = (
    struct.error, McapError, ValueError, KeyError, IndexError, zstandard.ZstdError,
    UnicodeDecodeError, OverflowError,
)
# A message definition mcap_ros2 cannot turn into a decoder (a type or field name that is not
# a ROS name, a malformed field or constant, wstring, a type that contains itself): the
# channel's messages that need that decoder are dropped and the file says which schema
# (never an uncaught error).
SCHEMA_ERRORS: tuple[type[BaseException], ...] = (
    *DAMAGE_ERRORS, InvalidSpecification, InvalidValue, TypeError, NotImplementedError,
    RecursionError, NameError,  # mcap_ros2: a field name that is not a ROS name
)
# ... and what decoding one message payload can raise (with such a schema, or JSON nested
# deeper than the parser's recursion limit): that message is dropped and counted.
MESSAGE_ERRORS: tuple[type[BaseException], ...] = (
    *DAMAGE_ERRORS, TypeError, AttributeError, json.JSONDecodeError, NotImplementedError,
    RecursionError,
)


def account_losses(
    scan: RecordingScan, decode_errors: dict[int, BaseException], summary_sound: bool
) -> None:
    """Add the end-of-scan damage notes to ``scan``: the first decoding error of each channel
    (``decode_errors``: channel id -> error), the contract messages dropped, and messages the
    Statistics record counts but the walk did not find (only from a sound summary, and not for
    a truncated file, whose missing tail is already its note)."""
    for cid, e in decode_errors.items():
        ch = scan.channels[cid]
        scan.damage.append(f"{ch.topic} ({ch.message_encoding}, schema {ch.schema_name!r}): "
                           f"messages undecodable, first {type(e).__name__}: {e}")
    if scan.n_undecodable:
        scan.damage.append(f"{scan.n_undecodable} contract messages undecodable, dropped")
    if scan.expected_messages is None or scan.truncated or not summary_sound:
        return
    lost = scan.expected_messages - scan.n_read
    if lost and scan.damaged_chunks:
        scan.damage.append(f"{lost} messages lost in damaged chunks (per the statistics)")
    elif lost:
        # e.g. a damaged opcode made a chunk look like a record to skip
        scan.damage.append(
            f"the file's statistics count {scan.expected_messages} messages, "
            f"{scan.n_read} were found"
        )
