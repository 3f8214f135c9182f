"""Fast packing of PDO payloads from a mapping (both ends of the link use one struct per PDO).

canopen's PdoMap decodes variable by variable through the object dictionary, which costs tens of
microseconds per frame; at 125 Hz x 6 drives x 3 PDOs that is a noticeable share of a core, so the
process data is packed and unpacked here with one precompiled `struct.Struct` per PDO. The mapping
itself (which objects, in which order) is still written to and read from the drive by canopen.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

from canopen import objectdictionary as odt
from canopen.objectdictionary import ObjectDictionary

from tdcr.errors import CanError

_FORMAT = {odt.INTEGER8: "b", odt.INTEGER16: "h", odt.INTEGER32: "i",
           odt.UNSIGNED8: "B", odt.UNSIGNED16: "H", odt.UNSIGNED32: "I"}


@dataclass(frozen=True)
class PdoLayout:
    """Objects of one PDO (index, subindex) and the struct that packs their values."""

    entries: tuple[tuple[int, int], ...]
    packer: struct.Struct

    @property
    def length(self) -> int:
        return self.packer.size

    def pack(self, values: Sequence[int]) -> bytes:
        return self.packer.pack(*values)

    def unpack(self, data: bytes | bytearray) -> tuple[int, ...]:
        return self.packer.unpack(data)


def layout(od: ObjectDictionary, entries: Sequence[tuple[int, int]]) -> PdoLayout:
    """Layout of byte-aligned integer objects mapped in this order."""
    fmt = "<"
    for index, sub in entries:
        try:
            obj = od[index]
            if not isinstance(obj, odt.ODVariable):
                obj = obj[sub]
        except KeyError as err:
            raise CanError(f"PDO maps 0x{index:04X}:{sub:02X}, which the EDS does not define") from err
        if obj.data_type not in _FORMAT:
            raise CanError(f"PDO maps 0x{index:04X}:{sub:02X} of data type 0x{obj.data_type:X}; "
                           "only 8/16/32-bit integers are supported")
        fmt += _FORMAT[obj.data_type]
    packer = struct.Struct(fmt)
    if packer.size > 8:
        raise CanError(f"PDO mapping of {packer.size} bytes exceeds the 8 bytes of a CAN frame")
    return PdoLayout(tuple(entries), packer)


def decode_mapping_entry(value: int) -> tuple[int, int, int]:
    """0x1600/0x1A00 entry -> (index, subindex, bit length) (CiA 301 Sec. 7.4.8.1)."""
    return value >> 16, (value >> 8) & 0xFF, value & 0xFF
