"""The default compilation cache folder: one per CPU, so no CPU loads another's programs."""

import os

from nerp_jax import compile_cache


def _cpuinfo(tmp_path, name, flags):
    path = tmp_path / name
    path.write_text(f"processor\t: 0\nmodel name\t: Some CPU\nflags\t\t: {flags}\n\n"
                    f"processor\t: 1\nmodel name\t: Some CPU\nflags\t\t: {flags}\n")
    return str(path)


def test_the_default_folder_is_named_by_the_cpu(tmp_path, monkeypatch):
    monkeypatch.delenv(compile_cache.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    want = os.path.join(str(tmp_path), "nerp_jax", "jax", compile_cache.host_tag())
    assert compile_cache.default_cache_dir() == want
    monkeypatch.setenv(compile_cache.CACHE_ENV, str(tmp_path / "mine"))  # the user's, as given
    assert compile_cache.default_cache_dir() == str(tmp_path / "mine")
    monkeypatch.setenv(compile_cache.CACHE_ENV, "off")
    assert compile_cache.default_cache_dir() is None


def test_cpus_with_other_instruction_sets_get_other_folders(tmp_path):
    avx2 = _cpuinfo(tmp_path, "a", "fpu sse2 avx avx2")
    same = _cpuinfo(tmp_path, "b", "avx2 avx sse2 fpu")  # flag order does not matter
    avx512 = _cpuinfo(tmp_path, "c", "fpu sse2 avx avx2 avx512f")
    assert compile_cache.host_tag(avx2) == compile_cache.host_tag(same)
    assert compile_cache.host_tag(avx2) != compile_cache.host_tag(avx512)
    assert compile_cache.host_tag(str(tmp_path / "none"))  # no cpuinfo: still a name
