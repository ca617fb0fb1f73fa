import os

from ciphernav import openmp


def test_threads_option_is_read_from_the_command_line_in_both_spellings():
    assert openmp.threads_option(["ciphernav", "serve", "--threads", "2"]) == "2"
    assert openmp.threads_option(["ciphernav", "demo", "--threads=1"]) == "1"
    assert openmp.threads_option(["ciphernav", "serve"]) is None


def test_configure_sets_passive_waiting_and_the_thread_count(monkeypatch):
    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    openmp.configure(["ciphernav", "serve", "--threads", "3"])
    assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE" and os.environ["OMP_NUM_THREADS"] == "3"
    monkeypatch.delenv("OMP_NUM_THREADS")
    openmp.configure(["ciphernav", "serve", "--threads", "many"])
    assert "OMP_NUM_THREADS" not in os.environ


def test_configure_falls_back_to_the_default_thread_count_without_the_option(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    openmp.configure(["bench/ops.py", "--json", "x.json"], default_threads="2")
    assert os.environ["OMP_NUM_THREADS"] == "2"
    openmp.configure(["bench/ops.py", "--threads=1"], default_threads="2")
    assert os.environ["OMP_NUM_THREADS"] == "1"
