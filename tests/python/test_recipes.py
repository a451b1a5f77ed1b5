"""The recipes (``training/recipes/*.toml``) and ``training.pipeline``: every recipe loads and its stages are valid
runs; the shipped models' recipes reproduce their cards' configs exactly (the card's reproduce line and data line
against the recipe's shipped stage) and the committed checkpoints the chains left (their ``train_config``); the
pipeline's plan, claims and errors; and a two-stage recipe trained, selected and shipped end to end on tiny
synthetic data (``--set``, the run folder's machine.txt / train.log / stage.json)."""
import json
import re
import shlex
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import pytest
import torch

from test_train import write_npz_folder
from training import export, pipeline, train_config

ROOT = Path(__file__).resolve().parents[2]
#: settings a card's reproduce line and a checkpoint do not pin for the recipe (where a run wrote, per-call budget,
#: hardware, presentation) and the start, compared on its own
SKIP = set(train_config.NOT_RECIPE) | {"minutes", "init_from"}
SHIPPED = ("suhmo-rnn", "suhmo-transformer", "delta", "l2-only")


def card_config(card: str) -> tuple[dict, str]:
    """The TrainConfig (as a dict) of a card's reproduce line with its data line's folder, and the text."""
    m = re.search(r"- reproduce: `python -m training\.train (.*?) --minutes MINUTES`", card)
    assert m, "the card has no reproduce line"
    args = train_config.build_parser().parse_args(shlex.split(m.group(1)) + ["--minutes", "1"])
    start, args.init_from = args.init_from, ""       # a run folder's checkpoint need not be here (a fresh clone)
    tc = {f.name: getattr(train_config.config_from_args(args), f.name) for f in fields(train_config.TrainConfig)}
    tc["init_from"] = start
    data_line = re.search(r"- data: `([^`]*)`", card).group(1)
    if "(default)" in data_line:          # the default of that day, one folder, as written by training.ship
        tc["data"] = data_line.replace(" (default)", "")
    return tc, card


def start_path(ref: str) -> tuple[str, str | None]:
    """(path, commit) of a start_file (``git:COMMIT:PATH`` or a path)."""
    if ref.startswith("git:"):
        _, commit, path = ref.split(":", 2)
        return path, commit
    return ref, None


def differences(want: dict, got: dict) -> dict:
    return {k: (want[k], got.get(k)) for k in want if k not in SKIP and want[k] != got.get(k)
            and not (isinstance(want[k], float) and isinstance(got.get(k), (int, float)) and float(got[k]) == want[k])}


# ---------------------------------------------------------------------------------------------- recipes
@pytest.mark.parametrize("name", pipeline.recipe_names())
def test_every_recipe_loads_and_every_stage_is_a_valid_run(name):
    recipe = pipeline.load_recipe(name)
    assert recipe.stages and recipe.name == name
    for st in recipe.stages:
        cfg = pipeline.settings(st, st.seeds[0] if st.seeds else None)
        path, commit = start_path(st.start_file) if st.start_file else ("", None)
        if st.start_from:
            assert st.start_file, f"{name}:{st.name} starts from {st.start_from} but names no committed start"
            if commit is None:
                assert (ROOT / path).is_file(), f"{name}:{st.name}: committed start {path} missing"
        cfg["init_from"] = str(ROOT / path) if path and commit is None else ""
        train_config.TrainConfig(**{**cfg, "out": "/tmp/unused"})          # raises on a setting that cannot work
        assert train_config.command_args(cfg), "a stage turns into a training.train command line"


@pytest.mark.parametrize("name", SHIPPED)
def test_the_shipped_recipe_reproduces_its_card_exactly(name):
    recipe = pipeline.load_recipe(name)
    stage = recipe.stage(recipe.ship_stage)
    got, card = card_config((ROOT / "assets" / "models" / f"{name}.md").read_text())
    want = pipeline.settings(stage)
    assert differences(want, got) == {}
    if stage.start_from:
        path, commit = start_path(stage.start_file)
        assert got["init_from"] == path
        if commit:
            assert commit in card, "the card names the commit of the weights file the stage started from"
    else:
        assert got["init_from"] == ""
    assert f"recipe file: `training/recipes/{name}.toml`" in card, "the card cites its recipe"
    if recipe.compose:                       # the parts the recipe adds at ship time are the card's config keys
        sizes = json.loads(re.search(r"- sizes \(`config`\): `(\{.*?\})`", card).group(1))
        c = recipe.compose
        assert sizes["mode_origin"] == c["mode_origin"]
        assert [sizes["activity_between"], sizes["activity_within"], sizes["activity_tau"]] == c["activity"]
        assert f"slow layer (SPEC 9.8, our addition to the paper): `{c['slow']}`" in card


def committed_checkpoints():
    """(recipe, stage, checkpoint) for every committed checkpoint a chain left: the starts the next stages take
    (``take = "last"`` / ``"snapshot:N"``) and the shipped SUHMo-RNN stage's own last checkpoint."""
    out = [("suhmo-rnn", "twoleak", "checkpoints-shared/twoleak-s1-last.pt")]
    for name in pipeline.recipe_names():
        recipe = pipeline.load_recipe(name)
        for st in recipe.stages:
            if st.start_from and st.take != "weights" and not st.start_file.startswith("git:"):
                out.append((name, st.start_from, st.start_file))
    return sorted(set(out))


@pytest.mark.parametrize("name,stage,path", committed_checkpoints())
def test_the_recipe_reproduces_the_committed_checkpoints_of_its_chain(name, stage, path):
    recipe = pipeline.load_recipe(name)
    st = recipe.stage(stage)
    ck = torch.load(ROOT / path, map_location="cpu", weights_only=True)
    # a setting added after the checkpoint was written did not exist then: the run had its default
    tc = {**{f.name: f.default for f in fields(train_config.TrainConfig)}, **ck["train_config"]}
    assert differences(pipeline.settings(st, tc.get("seed") if st.seeds else None), tc) == {}
    if st.start_file:
        assert tc["init_from"] == start_path(st.start_file)[0]
    if not st.config.get("max_iters"):       # a budget stage ran its minutes (within one log interval)
        assert abs(ck["train_info"]["minutes"] - st.minutes) < 0.5


@pytest.mark.parametrize("arm", ["full", "no-window-d", "no-joint-d", "no-pair-g"])
def test_the_ablations_recipe_reproduces_the_shipped_arms(arm):
    recipe = pipeline.load_recipe("ablations")
    got, card = card_config((ROOT / "assets" / "ablations" / f"ablation-{arm}.md").read_text())
    if got["data"] == "../shared/data":      # the arms ran on the default folders, not one
        got["data"] = ""
    assert differences(pipeline.settings(recipe.stage(arm), 1), got) == {}
    assert got["init_from"].endswith("it000500.pt")
    assert "recipe file: `training/recipes/ablations.toml`, stage `" + arm + "`" in card, "the card cites its recipe"
    assert "recipe file: `training/recipes/ablations.toml`, stage `" + arm + "`" in card, "the card cites its recipe"


# ---------------------------------------------------------------------------------------------- the pipeline
def write_recipe(tmp_path, body: str) -> str:
    p = tmp_path / "r.toml"
    p.write_text(body)
    return str(p)


@pytest.mark.parametrize("body,match", [
    ('[[stage]]\nname = "a"\nminutes = 1\nbogus = 2\n', "unknown key"),
    ('[ship]\nname = "x"\nstage = "a"\n[[stage]]\nname = "a"\nminutes = 1\n[stage.config]\nlr_gg = 1\n',
     "not a setting of training.train"),
    ('[ship]\nname = "x"\nstage = "a"\n[[stage]]\nname = "a"\nminutes = 1\n[stage.config]\nout = "x"\n',
     "set by the pipeline"),
    ('[ship]\nname = "x"\nstage = "b"\n[[stage]]\nname = "b"\nminutes = 1\nfrom = "c"\ntake = "last"\n',
     "must name a stage above it"),
    ('[ship]\nname = "x"\nstage = "a"\n[[stage]]\nname = "a"\nminutes = 0\n', "minutes"),
    ('[ship]\nname = "x"\nstage = "zz"\n[[stage]]\nname = "a"\nminutes = 1\n', "has no stage 'zz'"),
    ('[[stage]]\nname = "a"\nminutes = 1\n', r"\[ship\] needs name and stage"),
    ('[ship]\nname = "x"\nstage = "a"\n[[stage]]\nname = "a"\nminutes = 1\nselect = "worst"\n', "select must be"),
    ("name = [", "not valid TOML"),
])
def test_a_bad_recipe_is_refused_with_the_fix(tmp_path, body, match):
    with pytest.raises(pipeline.PipelineError, match=match):
        pipeline.load_recipe(write_recipe(tmp_path, body))


def test_unknown_recipe_and_bad_overrides_name_the_fix(capsys):
    assert pipeline.main(["no-such-recipe", "status"]) == 2
    assert "use one of" in capsys.readouterr().err
    with pytest.raises(pipeline.PipelineError, match="KEY a training.train setting"):
        pipeline.parse_overrides(["nonsense=1"])
    with pytest.raises(pipeline.PipelineError, match="takes a int"):
        pipeline.parse_overrides(["batch_pairs=two"])
    with pytest.raises(pipeline.PipelineError, match="the pipeline sets it"):
        pipeline.parse_overrides(["out=x"])
    assert pipeline.parse_overrides(["preset=tiny", "batch-pairs=2", "init_optim=true"]) == {
        "preset": "tiny", "batch_pairs": 2, "init_optim": True}


def test_finished_reads_the_log_budget_and_max_iters(tmp_path):
    st = pipeline.Stage(name="a", about="", minutes=10.0, config={})
    run = tmp_path / "a"
    run.mkdir()
    assert not pipeline.finished(st, run)
    (run / "last.pt").write_bytes(b"x")
    log = run / "log.jsonl"
    log.write_text(json.dumps({"type": "end", "iter": 50, "stop": "budget", "minutes": 4.0}) + "\n")
    assert not pipeline.finished(st, run) and pipeline.progress(run)["minutes"] == 4.0
    log.write_text(log.read_text() + json.dumps({"type": "end", "iter": 120, "stop": "budget", "minutes": 10.0}) + "\n")
    assert pipeline.finished(st, run)
    log.write_text(json.dumps({"type": "end", "iter": 7, "stop": "max_iters", "minutes": 1.0}) + "\n")
    assert pipeline.finished(st, run)
    log.write_text(log.read_text() + json.dumps({"type": "train", "iter": 9, "minutes": 1.5}) + "\n")
    assert not pipeline.finished(st, run), "a run that went on after its last end record is not finished"


def test_a_fresh_clone_trains_the_last_stage_from_its_committed_start(tmp_path, capsys):
    recipe = pipeline.load_recipe("suhmo-rnn")
    opts = pipeline.TrainOptions(minutes=1.0, runs=tmp_path, dry_run=True)
    assert pipeline.train(recipe, opts) == 0, "a dry run prints the plan and succeeds"
    out = capsys.readouterr().out
    assert "twoleak: start at 0.0 of 30 min, this call 1.00 min, from checkpoints-shared/twofullmom-s1-last.pt" in out
    assert "--init-from checkpoints-shared/twofullmom-s1-last.pt" in out and "--leak-scale-s 1.0" in out
    assert "1 run(s) of suhmo-rnn would train" in out and not list(tmp_path.iterdir()), "a dry run writes nothing"
    opts.from_scratch = True                  # without the committed starts the whole chain is needed, from round 1
    pipeline.train(recipe, opts)
    assert "round1: start at 0.0 of 35 min" in capsys.readouterr().out


def test_a_claimed_run_is_left_to_its_runner(tmp_path):
    run = tmp_path / "a"
    with pipeline._Claim(run) as mine:
        assert mine
        other = subprocess.run([sys.executable, "-c", "import sys; sys.path.insert(0, sys.argv[1]); "
                                "from pathlib import Path; from training import pipeline; "
                                "print(pipeline._Claim(Path(sys.argv[2])).__enter__())", str(ROOT), str(run)],
                               capture_output=True, text=True)
        assert other.stdout.strip() == "False"
    assert not (tmp_path / ".claims" / "a").exists()
    (tmp_path / ".claims" / "a").mkdir(parents=True)
    (tmp_path / ".claims" / "a" / "pid").write_text("999999999")   # a dead runner's claim is taken over
    with pipeline._Claim(run) as mine:
        assert mine


def test_two_stages_train_select_and_ship_end_to_end(tmp_path):
    write_npz_folder(tmp_path / "npz", frames=200)
    recipe = write_recipe(tmp_path, f'''
name = "tiny"
runs = "{tmp_path / 'runs'}"
[ship]
name = "tiny-rnn"
stage = "second"
[defaults]
kind = "suhmo-rnn"
preset = "tiny"
data = "{tmp_path / 'npz'}"
batch_pairs = 2
val_every = 3
val_n = 8
val_frames = 10
log_every = 1
[[stage]]
name = "first"
minutes = 5
[stage.config]
max_iters = 3
[[stage]]
name = "second"
from = "first"
take = "last"
minutes = 5
select = "last"
[stage.config]
max_iters = 5
init_optim = true
''')
    common = ["--device", "cpu"]
    r = subprocess.run([sys.executable, "-m", "training.pipeline", recipe, "train", *common, "--set", "seed=3"],
                       cwd=ROOT, capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    runs = tmp_path / "runs"
    for name in ("first/last.pt", "second/last.pt", "second/stage.json", "second/train.log", "second/machine.txt"):
        assert (runs / name).is_file(), name
    info = json.loads((runs / "second" / "stage.json").read_text())
    assert info["init_from"].endswith("first/last.pt") and info["overrides"] == {"seed": 3}
    ck = torch.load(runs / "second" / "last.pt", map_location="cpu", weights_only=True)
    assert ck["iter"] == 5 and ck["train_config"]["seed"] == 3 and ck["train_config"]["init_optim"]
    again = subprocess.run([sys.executable, "-m", "training.pipeline", recipe, "train", *common, "--set", "seed=3"],
                           cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and "second: finished" in again.stdout, "a finished chain is not trained again"
    assets = tmp_path / "assets"
    r = subprocess.run([sys.executable, "-m", "training.pipeline", recipe, "ship", "--assets", str(assets)],
                       cwd=ROOT, capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert json.loads((runs / "second" / "selected.json").read_text())["checkpoint"] == "snapshots/it000005.pt"
    assert export.load(str(assets / "tiny-rnn.safetensors")) is not None
    assert "recipe file: `" in (assets / "tiny-rnn.md").read_text()
