"""Loading of the ETSI CPM ASN.1 modules (TS 103 324 Release 2 + CDD TS 102 894-2 V2.1.1).

The modules are not part of the project: :func:`compile_cpm_asn1` finds ``CPM-*.asn`` and the one
``ETSI-ITS-CDD.asn`` recursively under a directory the user names, rewrites two known traps of
asn1tools in the text (in memory; the files are never changed or copied) and compiles them for
UPER, once per directory, flags and file versions (cached):

1. ``vehicleSubClass TrafficParticipantType (unknown|passengerCar..tram|agricultural)`` is
   compiled by asn1tools as INTEGER(0..0); it becomes the 4-bit range ``(0..14)`` that other
   implementations use (the value set {0, 5..11, 14} is checked by :mod:`cavplan.v2x.cpm`).
2. ``ConstraintWrappedCpmContainers`` would get an extension bit that asn1c decoders do not
   read; it becomes ``SEQUENCE SIZE(1..8) OF WrappedCpmContainer`` (the containerId rule is
   checked by :mod:`cavplan.v2x.cpm`).

A rewrite whose target text is not found raises :class:`CodecError` ("expected definition of X
not found"), as do a missing directory, missing modules and compile errors (one-line messages).
"""

from __future__ import annotations

import functools
import re
from pathlib import Path

import asn1tools

from cavplan.io.safe_open import read_text
from cavplan.v2x.codec import CodecError, one_line

_VEHICLE_SUBCLASS_RE = re.compile(
    r"(vehicleSubClass\s+TrafficParticipantType\s*)"
    r"\(\s*unknown\s*\|\s*passengerCar\s*\.\.\s*tram\s*\|\s*agricultural\s*\)"
)
_CONTAINERS_RE = re.compile(r"ConstraintWrappedCpmContainers\s*::=\s*WrappedCpmContainers\s*\(")
_CONTAINERS_PLAIN = "ConstraintWrappedCpmContainers ::= SEQUENCE SIZE(1..8) OF WrappedCpmContainer"
_REQUIRED_TYPES = (
    "CollectivePerceptionMessage", "PerceivedObjectContainer", "OriginatingRsuContainer",
    "OriginatingVehicleContainer",
)  # fmt: skip


def find_cpm_modules(asn1_dir: str | Path) -> list[Path]:
    """The ``CPM-*.asn`` files and the one ``ETSI-ITS-CDD.asn`` under ``asn1_dir`` (recursive)."""
    d = Path(asn1_dir)
    if not d.is_dir():
        raise CodecError(f"ASN.1 directory {d}: not found or not a directory")
    cpm = sorted(p for p in d.rglob("CPM-*.asn") if p.is_file())
    cdd = sorted(p for p in d.rglob("ETSI-ITS-CDD.asn") if p.is_file())
    if not any(p.name == "CPM-PDU-Descriptions.asn" for p in cpm) or len(cdd) != 1:
        raise CodecError(
            f"ASN.1 directory {d}: expected CPM-PDU-Descriptions.asn, the other CPM-*.asn and "
            f"exactly one ETSI-ITS-CDD.asn; found {len(cpm)} CPM module(s), {len(cdd)} CDD"
        )
    return cpm + cdd


def _balanced_end(text: str, i: int, where: str) -> int:
    """Index just after the parenthesis closing the one at text[i]."""
    depth = 0
    for j in range(i, len(text)):
        depth += {"(": 1, ")": -1}.get(text[j], 0)
        if depth == 0:
            return j + 1
    raise CodecError(f"{where}: unbalanced parentheses in ConstraintWrappedCpmContainers")


def _times(n: int) -> str:
    return f" (found {n} times)" if n else ""


def read_cpm_asn1(
    asn1_dir: str | Path, *, fix_vehicle_subclass: bool = True, fix_container_list: bool = True
) -> str:
    """The text of the CPM modules under ``asn1_dir``, with the traps 1 and 2 rewritten (module
    docstring); the flags switch a rewrite off (to demonstrate the trap in tests)."""
    where = f"ASN.1 directory {asn1_dir}"
    try:
        text = "\n".join(read_text(p, 16 << 20) for p in find_cpm_modules(asn1_dir))
    except (OSError, UnicodeDecodeError) as e:  # (read_text: regular files only, ≤ 16 MiB)
        raise CodecError(f"{where}: cannot read the modules: {one_line(e)}") from e
    if fix_vehicle_subclass:
        text, n = _VEHICLE_SUBCLASS_RE.subn(r"\g<1>(0..14)", text)
        if n != 1:
            raise CodecError(
                f"{where}: expected definition of ObjectClass.vehicleSubClass "
                f"'TrafficParticipantType (unknown|passengerCar..tram|agricultural)' not found"
                f"{_times(n)}"
            )
    if fix_container_list:
        hits = list(_CONTAINERS_RE.finditer(text))
        if len(hits) != 1:
            raise CodecError(
                f"{where}: expected definition of ConstraintWrappedCpmContainers "
                f"'::= WrappedCpmContainers (...)' not found{_times(len(hits))}"
            )
        start, end = hits[0].start(), _balanced_end(text, hits[0].end() - 1, where)
        text = text[:start] + _CONTAINERS_PLAIN + text[end:]
    return text


@functools.lru_cache(maxsize=8)
def _compile_cached(key: tuple) -> asn1tools.compiler.Specification:
    asn1_dir, _files, fix1, fix2 = key
    text = read_cpm_asn1(asn1_dir, fix_vehicle_subclass=fix1, fix_container_list=fix2)
    try:
        spec = asn1tools.compile_string(text, "uper")
    except Exception as e:  # asn1tools raises ParseError, CompileError and others
        raise CodecError(f"ASN.1 directory {asn1_dir}: compile failed: {one_line(e)}") from e
    missing = [t for t in _REQUIRED_TYPES if t not in spec.types]
    if missing:
        raise CodecError(f"ASN.1 directory {asn1_dir}: types {missing} not defined")
    return spec


def compile_cpm_asn1(
    asn1_dir: str | Path, *, fix_vehicle_subclass: bool = True, fix_container_list: bool = True
) -> asn1tools.compiler.Specification:
    """The UPER specification of the CPM modules under ``asn1_dir`` (see :func:`read_cpm_asn1`),
    compiled once per directory, flags and file versions (cached)."""
    files = find_cpm_modules(asn1_dir)
    stamp = tuple((str(p), p.stat().st_mtime_ns, p.stat().st_size) for p in files)
    key = (str(Path(asn1_dir).resolve()), stamp, fix_vehicle_subclass, fix_container_list)
    return _compile_cached(key)
