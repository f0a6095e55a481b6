"""Property tests (hypothesis): random invalid configuration values, `--set` items and files are
refused with a ConfigError (CLI: exit 2) of one line naming the field, never a traceback."""

from __future__ import annotations

import string
import tempfile
from pathlib import Path
from typing import Any

import tomli_w
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from nullspace_balance.cli import app
from nullspace_balance.config import default_config_dict, load_config
from nullspace_balance.errors import ConfigError

DEFAULTS = default_config_dict()
FIELDS = sorted((s, k) for s, table in DEFAULTS.items() for k in table)
BOUNDED = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

scalars = st.one_of(
    st.booleans(),
    st.integers(min_value=-(10**6), max_value=10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(string.printable, max_size=12),
)
toml_values = st.recursive(
    scalars,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text("abc", max_size=3), inner),
    max_leaves=6,
)


def _wrong_kind(default: Any) -> st.SearchStrategy[Any]:
    """Values of a TOML kind the field does not take (strict: no coercion between kinds)."""
    tables = st.dictionaries(st.text("xyz", min_size=1, max_size=3), scalars, min_size=1)
    if isinstance(default, bool):
        return st.one_of(st.integers(), st.floats(), st.text(max_size=8), st.lists(scalars), tables)
    if isinstance(default, int):
        return st.one_of(
            st.booleans(), st.floats(), st.text(max_size=8), st.lists(scalars, min_size=1), tables
        )
    if isinstance(default, float):
        return st.one_of(st.booleans(), st.text(max_size=8), st.lists(scalars), tables)
    if isinstance(default, str):
        return st.one_of(st.booleans(), st.integers(), st.floats(), st.lists(scalars), tables)
    if isinstance(default, list):
        return st.one_of(st.booleans(), st.integers(), st.floats(), st.text(max_size=8), tables)
    raise AssertionError(f"a default of an unexpected kind: {default!r}")


def _one_line_naming(exc: ConfigError, field: str) -> None:
    message = str(exc)
    assert "\n" not in message and len(message) < 600
    assert field in message, message


@BOUNDED
@given(data=st.data(), field=st.sampled_from(FIELDS))
def test_a_value_of_the_wrong_kind_is_refused_naming_the_field(
    data: st.DataObject, field: tuple[str, str]
) -> None:
    section, key = field
    value = data.draw(_wrong_kind(DEFAULTS[section][key]))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "c.toml"
        path.write_text(tomli_w.dumps({section: {key: value}}))
        try:
            load_config(path)
        except ConfigError as exc:
            _one_line_naming(exc, f"{section}.{key}")
        else:
            raise AssertionError(f"{section}.{key} = {value!r} was accepted")


@BOUNDED
@given(item=st.text(max_size=40))
def test_any_set_item_is_either_accepted_or_refused_in_one_line(item: str) -> None:
    try:
        load_config(overrides=[item])
    except ConfigError as exc:
        assert "\n" not in str(exc)


@BOUNDED
@given(field=st.sampled_from(FIELDS), raw=st.text(max_size=30))
def test_any_set_value_is_either_accepted_or_refused_naming_the_field(
    field: tuple[str, str], raw: str
) -> None:
    assume("\n" not in raw and "\r" not in raw)
    section, key = field
    try:
        load_config(overrides=[f"{section}.{key}={raw}"])
    except ConfigError as exc:
        message = str(exc)
        assert "\n" not in message
        assert f"{section}.{key}" in message or "control.sample_time_s" in message, message


@BOUNDED
@given(content=st.binary(max_size=300) | st.text(max_size=200).map(str.encode))
def test_any_config_file_is_either_accepted_or_refused_in_one_line(content: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "c.toml"
        path.write_bytes(content)
        try:
            load_config(path)
        except ConfigError as exc:
            assert "\n" not in str(exc)


@BOUNDED
@given(
    document=st.dictionaries(
        st.sampled_from([*DEFAULTS, "nosuch"]),
        st.dictionaries(st.text(string.ascii_lowercase + "_", max_size=12), toml_values),
        max_size=3,
    )
)
def test_any_toml_document_is_either_accepted_or_refused_in_one_line(
    document: dict[str, Any],
) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "c.toml"
        path.write_text(tomli_w.dumps(document))
        try:
            load_config(path)
        except ConfigError as exc:
            assert "\n" not in str(exc)


runner = CliRunner()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), field=st.sampled_from(FIELDS))
def test_the_cli_refuses_invalid_set_values_with_exit_2_and_one_line(
    data: st.DataObject, field: tuple[str, str]
) -> None:
    section, key = field
    value = data.draw(_wrong_kind(DEFAULTS[section][key]))
    rendered = (
        tomli_w.dumps({"v": value}).split("=", 1)[1].strip() if "\n" not in str(value) else ""
    )
    assume(rendered and "\n" not in rendered and not isinstance(value, dict))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        result = runner.invoke(
            app, ["run", "hold", "--set", f"{section}.{key}={rendered}", "--out", str(out)]
        )
        lines = [ln for ln in result.output.splitlines() if ln.strip()]
        assert result.exit_code == 2, result.output
        assert len(lines) == 1 and "Traceback" not in result.output
        assert f"{section}.{key}" in lines[0]
        assert not out.exists()  # refused before anything ran or was written


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(content=st.binary(min_size=1, max_size=200))
def test_the_cli_refuses_invalid_config_files_with_exit_2_and_one_line(content: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "c.toml"
        path.write_bytes(content)
        try:
            load_config(path)
        except ConfigError:
            pass
        else:
            assume(False)  # a valid file would start a run
        out = Path(tmp) / "out"
        result = runner.invoke(app, ["run", "hold", "--config", str(path), "--out", str(out)])
        lines = [ln for ln in result.output.splitlines() if ln.strip()]
        assert result.exit_code == 2 and len(lines) == 1, result.output
        assert not out.exists()


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    option=st.sampled_from(["--duration", "--seed", "--config", "--set", "--out"]),
    value=st.text(max_size=20),
)
def test_any_option_value_is_refused_in_one_line_with_exit_2(option: str, value: str) -> None:
    """Through the script's entry point; a pendulum mass of -1 guarantees a refusal even when the
    random value happens to be valid."""
    import contextlib
    import io

    from nullspace_balance.cli import main

    assume(not value.startswith("-") and "\x00" not in value)
    with tempfile.TemporaryDirectory() as tmp:
        out = str(Path(tmp) / "out")
        args = ["run", "hold", "--set", "pendulum.mass_kg=-1", "--out", out, option, value]
        stdout, stderr = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            try:
                main(args)
            except SystemExit as exc:
                code = exc.code
            else:
                code = 0
        text = stdout.getvalue() + stderr.getvalue()
        lines = [ln for ln in text.splitlines() if ln.strip()]
        assert code == 2 and len(lines) == 1 and lines[0].startswith("error: "), text
        assert "Traceback" not in text
