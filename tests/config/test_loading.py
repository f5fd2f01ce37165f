"""Reading files: extends composition, YAML hygiene, and errors that point at the right line."""

from __future__ import annotations

import pytest

from orchestrator.config import ConfigError, load, resolve


def problems(excinfo) -> list[str]:
    return [str(p) for p in excinfo.value.problems]


def test_extends_chain_deep_merges_and_nearest_file_wins(write, tmp_path):
    write("common/root.yaml", """
        name: root
        description: from root
        seed: 1
        stages:
          cfgtest_source:
            episodes: 7
            label: root
            sizes: [9, 9, 9]
    """)
    write("configs/base.yaml", """
        extends: ../common/root.yaml
        name: base
        stages:
          cfgtest_source:
            label: base
            sizes: [4]
          cfgtest_model:
            optim: {name: sgd}
    """)
    main = write("configs/exp.yaml", """
        extends: base.yaml
        name: exp
        stages:
          cfgtest_model:
            optim: {betas: [0.5, 0.6]}
            epochs: 5
    """)
    exp = load(main)
    assert exp.name == "exp"
    assert exp.description == "from root" and exp.seed == 1
    src = exp.stage_config("cfgtest_source")
    assert src.episodes == 7            # only the root sets it
    assert src.label == "base"          # nearer file wins
    assert src.sizes == [4]             # lists are replaced, not merged
    model = exp.stage_config("cfgtest_model")
    assert model.optim.name == "sgd" and model.optim.betas == (0.5, 0.6)  # mappings merge
    assert model.epochs == 5


def test_extends_list_later_entries_win(write):
    write("a.yaml", "stages: {cfgtest_source: {episodes: 1, label: a}}\n")
    write("b.yaml", "stages: {cfgtest_source: {label: b}}\n")
    main = write("x.yaml", "extends: [a.yaml, b.yaml]\nname: x\n")
    src = load(main).stage_config("cfgtest_source")
    assert (src.episodes, src.label) == (1, "b")


def test_extends_cycle_names_the_chain(write, tmp_path):
    write("a.yaml", "extends: b.yaml\nname: a\n")
    write("b.yaml", "extends: c.yaml\n")
    write("c.yaml", "extends: a.yaml\n")
    with pytest.raises(ConfigError) as e:
        load(tmp_path / "a.yaml")
    msg = str(e.value)
    assert "extends cycle" in msg
    assert "a.yaml -> " in msg and "b.yaml -> " in msg and "c.yaml -> " in msg
    assert e.value.problems[0].file.endswith("c.yaml") and e.value.problems[0].line == 1


def test_self_extension_is_a_cycle(write):
    main = write("a.yaml", "name: a\nextends: ./a.yaml\n")
    with pytest.raises(ConfigError, match="extends cycle"):
        load(main)


def test_diamond_is_not_a_cycle(write):
    write("root.yaml", "stages: {cfgtest_source: {episodes: 3}}\n")
    write("l.yaml", "extends: root.yaml\n")
    write("r.yaml", "extends: root.yaml\n")
    main = write("x.yaml", "extends: [l.yaml, r.yaml]\nname: x\n")
    assert load(main).stage_config("cfgtest_source").episodes == 3


def test_missing_extended_file_names_the_file_that_extends_it(write, tmp_path):
    write("base.yaml", "name: b\n\nextends: nowhere.yaml\n")
    main = write("x.yaml", "extends: base.yaml\n")
    with pytest.raises(ConfigError) as e:
        load(main)
    (p,) = e.value.problems
    assert p.file == str(tmp_path / "base.yaml") and p.line == 3 and p.key == "extends"
    assert "not found" in p.message and "nowhere.yaml" in p.message


def test_missing_main_file(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load(tmp_path / "absent.yaml")


def test_file_names_in_messages_are_as_the_user_wrote_them(write, tmp_path, monkeypatch):
    write("configs/base.yaml", "name: b\nstages:\n  cfgtest_source:\n    episodes: 0\n")
    write("configs/x.yaml", "extends: base.yaml\n")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as e:
        load("configs/x.yaml")
    assert problems(e) == ["configs/base.yaml:4: stages.cfgtest_source.episodes: expected an integer >= 1, got 0"]


def test_type_error_points_to_the_file_in_the_chain_that_set_it(write, tmp_path):
    write("root.yaml", """
        name: r
        stages:
          cfgtest_model:
            lr: 0.1
          cfgtest_source: {}
    """)
    write("mid.yaml", """
        extends: root.yaml
        # a comment
        stages:
          cfgtest_model:
            epochs: many
    """)
    main = write("top.yaml", "extends: mid.yaml\nseed: nope\n")
    with pytest.raises(ConfigError) as e:
        load(main)
    by_key = {p.key: p for p in e.value.problems}
    assert by_key["stages.cfgtest_model.epochs"].file == str(tmp_path / "mid.yaml")
    assert by_key["stages.cfgtest_model.epochs"].line == 5
    assert by_key["stages.cfgtest_model.epochs"].message == "expected an integer, got 'many'"
    assert by_key["seed"].file == str(tmp_path / "top.yaml") and by_key["seed"].line == 2


def test_replaced_value_takes_the_line_of_the_replacing_file(write, tmp_path):
    write("root.yaml", "name: r\nstages:\n  cfgtest_source:\n    sizes: [1, 2]\n")
    main = write("top.yaml", "extends: root.yaml\n\nstages:\n  cfgtest_source:\n    sizes: [x]\n")
    with pytest.raises(ConfigError) as e:
        load(main)
    (p,) = e.value.problems
    assert (p.file, p.line, p.key) == (str(main), 5, "stages.cfgtest_source.sizes.0")


def test_unknown_key_gives_dotted_key_line_and_close_names(write, tmp_path):
    main = write("x.yaml", """
        name: x
        stages:
          cfgtest_source: {}
          cfgtest_model:
            epochs: 2
            epocs: 3
            optim:
              nmae: sgd
        seeed: 1
    """)
    with pytest.raises(ConfigError) as e:
        load(main)
    by_key = {p.key: p for p in e.value.problems}
    assert set(by_key) == {"stages.cfgtest_model.epocs", "stages.cfgtest_model.optim.nmae", "seeed"}
    assert by_key["stages.cfgtest_model.epocs"].line == 6
    assert "did you mean 'epochs'" in by_key["stages.cfgtest_model.epocs"].message
    assert by_key["stages.cfgtest_model.optim.nmae"].line == 8
    assert "'name'" in by_key["stages.cfgtest_model.optim.nmae"].message
    assert by_key["seeed"].line == 9 and "'seed'" in by_key["seeed"].message


def test_missing_required_key(write):
    main = write("x.yaml", "stages:\n  cfgtest_source: {}\n")
    with pytest.raises(ConfigError) as e:
        load(main)
    (p,) = e.value.problems
    assert p.key == "name" and "missing" in p.message


def test_stage_without_body_takes_all_defaults(write):
    main = write("x.yaml", "name: x\nstages:\n  cfgtest_source:\n")
    assert load(main).stage_config("cfgtest_source").episodes == 10


@pytest.mark.parametrize("text, line, words", [
    ("name: x\nstages: [unclosed\n", 3, "YAML syntax error"),
    ("name: x\n  bad: indent\n", 2, "YAML syntax error"),
    ("name: x\nname: y\n", 2, "duplicate key 'name' (first set on line 1)"),
    ("name: x\nstages:\n  cfgtest_source:\n    episodes: 1\n    episodes: 2\n", 5, "first set on line 4"),
    ("name: x\n1: one\n", 2, "keys must be strings"),
    ("name: x\n? [a, b]\n: v\n", 2, "keys must be strings"),
    ("name: !!python/object:os.system {}\n", 1, "unsupported YAML tag !!python/object:os.system"),
    ("name: !!python/name:os.system\n", 1, "unsupported YAML tag"),
    ("name: !custom x\n", 1, "unsupported YAML tag !custom"),
    ("name: !!binary aGVsbG8=\n", 1, "unsupported YAML tag !!binary"),
    ("seed: !!int abc\nname: x\n", 1, "not a valid !!int"),
    ("- a\n- b\n", 1, "expected a mapping at the top level, got a list"),
    ("just text\n", 1, "expected a mapping at the top level"),
    ("name: x\nstages: {a: \x00}\n", 2, "not valid YAML text"),
    ("a: &a [*a]\n", None, "recursive"),
])
def test_bad_yaml_is_a_config_error(write, text, line, words):
    main = write("x.yaml", "")
    main.write_text(text)
    with pytest.raises(ConfigError) as e:
        load(main)
    assert words in str(e.value)
    if line is not None:
        assert e.value.problems[0].line == line


def test_empty_file_binary_junk_and_deep_nesting(write, tmp_path):
    empty = write("empty.yaml", "")
    with pytest.raises(ConfigError, match="empty document"):
        load(empty)
    junk = tmp_path / "junk.yaml"
    junk.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(ConfigError, match="UTF-8"):
        load(junk)
    deep = write("deep.yaml", "name: x\nstages: " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(ConfigError, match="nested deeper"):
        load(deep)
    deep_maps = write("deep2.yaml", "name: x\nstages: " + "{a: " * 100 + "1" + "}" * 100 + "\n")
    with pytest.raises(ConfigError, match="nested deeper"):
        load(deep_maps)


def test_alias_bombs_are_bounded(write):
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    for i in range(1, 9):
        prev = f"*a{i - 1}"
        lines.append(f"a{i}: &a{i} [{', '.join([prev] * 10)}]")
    main = write("bomb.yaml", "\n".join(lines) + "\nname: x\n")
    with pytest.raises(ConfigError, match="too large"):
        load(main)


def test_merge_keys_fill_in_without_overriding(write):
    main = write("y.yaml", """
        name: x
        stages:
          cfgtest_source: &d {episodes: 4, label: d}
          other:
            label: own
            <<: *d
            kind: cfgtest_source
    """)
    exp = load(main)
    assert exp.stage_config("other").episodes == 4 and exp.stage_config("other").label == "own"


def test_bad_extends_values(write):
    main = write("x.yaml", "name: x\nextends: 3\n")
    with pytest.raises(ConfigError, match="expected a file name"):
        load(main)
    main = write("y.yaml", "name: x\nextends: /etc/passwd\n")
    with pytest.raises(ConfigError, match="relative"):
        load(main)


def test_resolve_without_sweeps_gives_one_run_with_sources(write, tmp_path):
    write("base.yaml", "name: b\nstages: {cfgtest_source: {}}\n")
    main = write("x.yaml", "extends: base.yaml\n")
    (run,) = resolve(main)
    assert run.point == {}
    assert set(run.sources) == {"x.yaml", "base.yaml"}
    assert run.sources["base.yaml"] == (tmp_path / "base.yaml").read_text()
