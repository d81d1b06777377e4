"""What an x86_64 ELF shared library needs from the system: its NEEDED libraries and, per
undefined dynamic symbol, the symbol version it binds to and the library that version is
recorded for (``.gnu.version_r``). Used by build_fmus.py to state the platform floor of
every binary it ships (documentation/externalDependencies.txt); tests/test_fmu_portability.py
checks the same facts against binutils' readelf. Standard library only.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field

SHT_DYNSYM, SHT_DYNAMIC = 11, 6
SHT_GNU_VERSYM, SHT_GNU_VERNEED = 0x6FFFFFFF, 0x6FFFFFFE
DT_NEEDED = 1


@dataclass
class ElfNeeds:
    """``needed``: the DT_NEEDED names in order; ``undefined``: symbol name -> (library,
    version) for every undefined dynamic symbol (("", "") if unversioned)."""
    needed: list[str] = field(default_factory=list)
    undefined: dict[str, tuple[str, str]] = field(default_factory=dict)

    def highest(self, prefix: str) -> tuple[int, ...] | None:
        """The newest version ``<prefix>_a.b.c`` any symbol needs (e.g. "GLIBC"), or None."""
        found = [tuple(int(x) for x in version[len(prefix) + 1:].split("."))
                 for _, version in self.undefined.values()
                 if version.startswith(prefix + "_") and version[len(prefix) + 1:][:1].isdigit()]
        return max(found) if found else None


def _string(data: bytes, offset: int) -> str:
    return data[offset:data.index(b"\0", offset)].decode("utf-8", "replace")


def elf_needs(data: bytes) -> ElfNeeds:
    """Parse a little-endian ELF64 file (its bytes). Raises ValueError for anything else."""
    if data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
        raise ValueError("not a little-endian 64-bit ELF file")
    shoff, = struct.unpack_from("<Q", data, 0x28)
    shentsize, shnum = struct.unpack_from("<HH", data, 0x3A)
    sections = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize)
                for i in range(shnum)]
    # (name, type, flags, addr, offset, size, link, info, addralign, entsize)

    def body(s):
        return data[s[4]:s[4] + s[5]]

    out = ElfNeeds()
    by_type = {}
    for s in sections:
        by_type.setdefault(s[1], s)
    dynamic = by_type.get(SHT_DYNAMIC)
    if dynamic is not None:
        strtab = body(sections[dynamic[6]])
        raw = body(dynamic)
        for k in range(0, len(raw) - 15, 16):
            tag, value = struct.unpack_from("<qQ", raw, k)
            if tag == 0:
                break
            if tag == DT_NEEDED:
                out.needed.append(_string(strtab, value))
    versions = {}                                   # version index -> (library, version)
    verneed = by_type.get(SHT_GNU_VERNEED)
    if verneed is not None:
        strtab, raw, at = body(sections[verneed[6]]), body(verneed), 0
        for _ in range(verneed[7]):
            _, count, file_, aux, next_ = struct.unpack_from("<HHIII", raw, at)
            a = at + aux
            for _ in range(count):
                _, _, other, name, anext = struct.unpack_from("<IHHII", raw, a)
                versions[other] = (_string(strtab, file_), _string(strtab, name))
                a += anext
            if next_ == 0:
                break
            at += next_
    dynsym, versym = by_type.get(SHT_DYNSYM), by_type.get(SHT_GNU_VERSYM)
    if dynsym is not None:
        strtab, raw = body(sections[dynsym[6]]), body(dynsym)
        vs = body(versym) if versym is not None else b""
        for i in range(1, len(raw) // 24):
            name, _, _, shndx, _, _ = struct.unpack_from("<IBBHQQ", raw, i * 24)
            if shndx != 0 or name == 0:             # defined here, or no name
                continue
            index = struct.unpack_from("<H", vs, 2 * i)[0] & 0x7FFF if vs else 0
            out.undefined[_string(strtab, name)] = versions.get(index, ("", ""))
    return out
