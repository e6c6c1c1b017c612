"""How records name files: relative to the checkout that holds them, so that records written
from a pinned worktree, or with an absolute `--out`, read the same on every clone."""
import os

from common.io import recorded_path


def test_a_path_in_a_checkout_is_recorded_relative_to_it(tmp_path, monkeypatch):
    main, worktree = tmp_path / "main", tmp_path / "wt"
    (main / ".git").mkdir(parents=True)
    worktree.mkdir()
    (worktree / ".git").write_text("gitdir: ../main/.git/worktrees/wt\n")  # a worktree's .git is a file
    (main / "results" / "reach").mkdir(parents=True)
    monkeypatch.chdir(worktree)
    assert recorded_path(main / "results" / "reach" / "eval") == "results/reach/eval"
    assert recorded_path("results/tbox/eval") == "results/tbox/eval"  # relative to the worktree
    assert recorded_path(os.path.join("..", "main", "results", "reach")) == "results/reach"


def test_a_path_outside_any_checkout_is_kept(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    if any((p / ".git").exists() for p in tmp_path.resolve().parents):
        return  # tmp_path lies inside a checkout on this machine: nothing outside to test
    assert recorded_path("out/eval/./x") == "out/eval/x"
