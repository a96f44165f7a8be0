"""Mitsuba variant choice: LLVM 15/16 never chosen, a bad library fails its
probe in a child process (this one survives), unknown variants are refused."""

from __future__ import annotations

import pytest

from depthlight_usd.errors import InvalidParameterError
from depthlight_usd.render import variant


@pytest.mark.parametrize("name, major", [("libLLVM-19.so", 19), ("libLLVM.so.19.1", 19), ("libLLVM-14.0.6.so.1", 14),
                                         ("libLLVM-15.so", 15), ("/usr/lib/llvm-17/lib/libLLVM.so", 17)])
def test_llvm_major_from_file_names(name, major):
    assert variant.llvm_major(name) == major


def test_candidates_skip_aborting_and_old_llvm(tmp_path, monkeypatch):
    monkeypatch.delenv("DEPTHLIGHT_LIBLLVM", raising=False)
    for name in ("libLLVM-14.so", "libLLVM-15.so", "libLLVM-16.so.1", "libLLVM-18.so", "libLLVM-20.so"):
        (tmp_path / name).write_bytes(b"not a library")
    found = variant.llvm_candidates(globs=(str(tmp_path / "libLLVM*"),))
    assert [major for major, _ in found] == [20, 18]


def test_a_broken_library_fails_the_probe_without_killing_us(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    fake = tmp_path / "libLLVM-19.so"
    fake.write_bytes(b"\x7fELF garbage")
    assert variant.probe_llvm(str(fake), timeout_s=120) is False
    assert (tmp_path / "cache" / "depthlight-usd" / "llvm-probe.json").is_file()


def test_unknown_variant_is_refused():
    with pytest.raises(InvalidParameterError, match="choose one of"):
        variant.choose_variant("cuda_ad_rgb")
