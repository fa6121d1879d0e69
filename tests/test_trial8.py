"""Defects an eighth new-user trial (candidefit installed as a package, used away from its
checkout) found: each test failed before its fix."""

from __future__ import annotations

import json


def test_evaluate_reads_its_data_from_candidefit_shared(shared_dir, model_path, tmp_path, monkeypatch, capsys):
    """``$CANDIDEFIT_SHARED`` is the data folder of every ``evaluate`` data set, as of ``demo``
    (trial 8: an installed copy looked for MUCT under ``venv/lib/shared`` whatever the variable said)."""
    from candidefit.cli.app import main

    (tmp_path / "muct").mkdir()
    lines = (shared_dir / "muct" / "muct68.csv").read_text().splitlines()[:4]  # the header and 3 faces
    (tmp_path / "muct" / "muct68.csv").write_text("\n".join(lines) + "\n")
    monkeypatch.setenv("CANDIDEFIT_SHARED", str(tmp_path))
    rc = main(["evaluate", "muct", "--variants", "DLT-S-lambda", "--json", "--model", str(model_path)])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["config"]["muct"] == str(tmp_path / "muct" / "muct68.csv")
    (tmp_path / "muct" / "muct68.csv").unlink()
    assert main(["evaluate", "muct", "--model", str(model_path)]) == 2
    assert capsys.readouterr().err.endswith(": CANDIDEFIT_SHARED: MUCT landmark file not found\n")


def test_an_installed_copy_says_to_set_candidefit_shared(model_path, monkeypatch, capsys):
    """Without the variable an installed copy has no ../shared: the error says what to set."""
    import candidefit.util.paths as paths
    from candidefit.cli.app import main

    monkeypatch.delenv("CANDIDEFIT_SHARED", raising=False)
    monkeypatch.setattr(paths, "in_source_checkout", lambda *a: False)
    monkeypatch.setattr(paths, "shared_dir", lambda: paths.Path("/nonexistent/lib/shared"))
    assert main(["evaluate", "aflw2000", "--model", str(model_path)]) == 2
    err = capsys.readouterr().err
    assert "the default of --aflw (an installed copy has no ../shared: set CANDIDEFIT_SHARED" in err, err


def test_a_damaged_installed_model_is_replaced_without_force(monkeypatch, tmp_path, shared_dir, capsys):
    """A truncated per-user model (no fit can read it) is replaced by ``model install FILE`` with a
    warning; it asked for ``--force`` (trial 8: 'holds another model (fingerprint unreadable ...)')."""
    import candidefit.model.lookup as lookup
    from candidefit.cli.app import main

    good = shared_dir / "candide3" / "candide3.wfm"
    dest = tmp_path / "user" / "candide3.wfm"
    dest.parent.mkdir()
    dest.write_bytes(good.read_bytes()[:5000])
    monkeypatch.setattr(lookup, "user_model_path", lambda: dest)
    assert main(["model", "install", str(good)]) == 0
    assert "candidefit: warning: replacing a damaged model: " in capsys.readouterr().err
    assert dest.read_bytes() == good.read_bytes()


def test_an_installed_copy_finds_the_model_in_candidefit_shared(monkeypatch, tmp_path, shared_dir):
    """``$CANDIDEFIT_SHARED/candide3/candide3.wfm`` is searched after the per-user folder, so one
    variable gives an installed copy the model and the data."""
    import candidefit.model.lookup as lookup

    data = tmp_path / "data"
    (data / "candide3").mkdir(parents=True)
    (data / "candide3" / "candide3.wfm").write_bytes((shared_dir / "candide3" / "candide3.wfm").read_bytes())
    monkeypatch.delenv("CANDIDEFIT_MODEL", raising=False)
    monkeypatch.setenv("CANDIDEFIT_SHARED", str(data))
    monkeypatch.setattr(lookup, "user_model_path", lambda: tmp_path / "user" / "candide3.wfm")
    monkeypatch.setattr(lookup, "in_source_checkout", lambda *a: False)
    assert [how for how, _ in lookup.model_search_path()] == ["per-user data directory", "$CANDIDEFIT_SHARED"]
    assert lookup.find_model() == data / "candide3" / "candide3.wfm"
