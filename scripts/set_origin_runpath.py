#!/usr/bin/env python3
"""Keeps only the $ORIGIN-relative entries of an ELF file's DT_RUNPATH, in place, without patchelf.

    python3 scripts/set_origin_runpath.py BINARY          # rewrite; prints the new RUNPATH
    python3 scripts/set_origin_runpath.py --print BINARY  # print the RUNPATH only

groco's build.rs links `groco` with RUNPATH `<checkout libtorch>:$ORIGIN/../lib/groco/torch/lib`.
The $ORIGIN entries are the tail of that string in .dynstr, so pointing the DT_RUNPATH entry at
the tail (an 8-byte edit of .dynamic) drops the checkout path: no string grows, nothing moves.
Only 64-bit little-endian ELF (x86-64, aarch64) is handled; anything else is an error.
"""
import struct
import sys

DT_NULL, DT_STRTAB, DT_RPATH, DT_RUNPATH = 0, 5, 15, 29
PT_LOAD, PT_DYNAMIC = 1, 2


def fail(msg):
    sys.exit(f"set_origin_runpath: {msg}")


def parse(data, path):
    if data[:4] != b"\x7fELF":
        fail(f"{path}: not an ELF file")
    if data[4] != 2 or data[5] != 1:
        fail(f"{path}: only 64-bit little-endian ELF is handled (class {data[4]}, data {data[5]})")
    phoff, = struct.unpack_from("<Q", data, 0x20)
    phentsize, phnum = struct.unpack_from("<HH", data, 0x36)
    loads, dynamic = [], None
    for i in range(phnum):
        off = phoff + i * phentsize
        p_type, = struct.unpack_from("<I", data, off)
        p_offset, p_vaddr = struct.unpack_from("<QQ", data, off + 8)
        p_filesz, = struct.unpack_from("<Q", data, off + 32)
        if p_type == PT_LOAD:
            loads.append((p_vaddr, p_offset, p_filesz))
        elif p_type == PT_DYNAMIC:
            dynamic = (p_offset, p_filesz)
    if dynamic is None:
        fail(f"{path}: no PT_DYNAMIC segment (a static binary?)")
    entries, strtab = [], None
    for off in range(dynamic[0], dynamic[0] + dynamic[1], 16):
        tag, val = struct.unpack_from("<qQ", data, off)
        if tag == DT_NULL:
            break
        entries.append((tag, val, off))
        if tag == DT_STRTAB:
            strtab = val
    if strtab is None:
        fail(f"{path}: no DT_STRTAB")
    for vaddr, offset, size in loads:
        if vaddr <= strtab < vaddr + size:
            return entries, strtab - vaddr + offset
    fail(f"{path}: DT_STRTAB 0x{strtab:x} is in no PT_LOAD segment")


def cstr(data, off):
    end = data.index(b"\0", off)
    return data[off:end].decode("utf-8", "surrogateescape")


def main(argv):
    print_only = "--print" in argv
    args = [a for a in argv if a != "--print"]
    if len(args) != 1:
        fail("usage: set_origin_runpath.py [--print] BINARY")
    path = args[0]
    with open(path, "rb") as f:
        data = bytearray(f.read())
    entries, strtab_off = parse(data, path)
    runpaths = [(val, off) for tag, val, off in entries if tag == DT_RUNPATH]
    if any(tag == DT_RPATH for tag, _, _ in entries):
        fail(f"{path}: has a DT_RPATH (expected DT_RUNPATH only, as GNU ld writes by default)")
    if len(runpaths) != 1:
        fail(f"{path}: {len(runpaths)} DT_RUNPATH entries, expected 1")
    val, entry_off = runpaths[0]
    old = cstr(data, strtab_off + val)
    if print_only:
        print(old)
        return
    parts = old.split(":")
    keep = [p for p in parts if p.startswith("$ORIGIN")]
    if not keep:
        fail(f"{path}: RUNPATH '{old}' has no $ORIGIN entry (was groco built with crates/groco-cli/build.rs?)")
    if parts[len(parts) - len(keep):] != keep:
        fail(f"{path}: RUNPATH '{old}': the $ORIGIN entries are not its tail, cannot drop the others in place")
    new = ":".join(keep)
    skip = len(old.encode("utf-8", "surrogateescape")) - len(new.encode("utf-8", "surrogateescape"))
    struct.pack_into("<Q", data, entry_off + 8, val + skip)
    if cstr(data, strtab_off + val + skip) != new:
        fail(f"{path}: internal error: the rewritten RUNPATH does not read back as '{new}'")
    with open(path, "r+b") as f:
        f.write(data)
    print(new)


if __name__ == "__main__":
    main(sys.argv[1:])
