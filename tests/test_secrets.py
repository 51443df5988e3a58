"""Secrets stay secret (issue 27, item 8): what counts as a secret, and that it is never
shown in an error message."""

import os

import pytest

# the rules, without processes -------------------------------------------------------------------
def test_what_counts_as_a_secret():
    from plem_runtime.secrets import is_secret, looks_secret

    for name in ("api_key", "token", "PLEM_BRIDGE_TOKEN", "password", "db_passwd",
                 "client_secret", "private-key", "key", "keys", "apiKey", "credentials"):
        assert looks_secret(name), name
    for name in ("host", "port", "keyframes", "monkey", "token_file", "key_path", "secret_dir",
                 "max_message_bytes", "origins"):
        assert not looks_secret(name), name
    assert is_secret("backend_params", declared=("backend_params",))


def test_secret_parameters_are_redacted_stripped_and_found_at_any_depth():
    from plem_runtime.secrets import REDACTED, redact, strip, values

    params = {"host": "0.0.0.0", "api_key": "k1-value", "login": "me", "empty_token": "",
              "policies": {"pi": {"type": "remote_openpi",
                                  "params": {"uri": "ws://gpu:8000", "api_key": "k2-value"}}},
              "peers": [{"name": "a", "password": "k3-value"}]}
    shown = redact(params, declared=("login",))
    assert shown["api_key"] == shown["login"] == REDACTED and shown["host"] == "0.0.0.0"
    assert shown["policies"]["pi"]["params"] == {"uri": "ws://gpu:8000", "api_key": REDACTED}
    assert shown["peers"] == [{"name": "a", "password": REDACTED}]
    assert shown["empty_token"] == ""  # nothing to hide: shown as it is
    kept = strip(params, declared=("login",))
    assert "api_key" not in kept and "login" not in kept and kept["host"] == "0.0.0.0"
    assert kept["policies"]["pi"]["params"] == {"uri": "ws://gpu:8000"}
    assert sorted(values(params, declared=("login",))) == ["k1-value", "k2-value", "k3-value",
                                                           "me"]
    assert params["api_key"] == "k1-value"  # copies: the plan itself is left as it is


def test_a_secret_variable_reaches_only_the_components_that_declare_it():
    from plem_runtime.secrets import component_env

    environ = {"PATH": "/bin", "HF_TOKEN": "user's", "PLEM_BRIDGE_TOKEN": "b",
               "PLEM_AI_API_KEY": "a", "PLEM_UNDECLARED_SECRET": "u", "PLEM_LAUNCH_ROOT": "/r"}
    declared = {"bridge": ["PLEM_BRIDGE_TOKEN"], "ai_server": ["PLEM_AI_API_KEY"],
                "rt_driver": []}
    shared, own = component_env(environ, declared, "bridge")
    assert own == {"PLEM_BRIDGE_TOKEN": "b"}
    assert shared == {"PATH": "/bin", "HF_TOKEN": "user's", "PLEM_LAUNCH_ROOT": "/r"}
    assert component_env(environ, declared, "rt_driver") == (shared, {})


def test_the_mask_hides_every_secret_value_in_a_line():
    from plem_runtime.secrets import Masker

    mask = Masker(["abcdef", "abcdefgh", "xy"])
    assert mask("key abcdefgh and abcdef, xy") == "key *** and ***, xy"  # xy: too short


def test_an_invalid_secret_parameter_is_not_echoed_in_the_error():
    import msgspec

    from plem_runtime.errors import ConfigError
    from plem_runtime.plan import load_config

    class Login(msgspec.Struct):
        password: int = 0

    with pytest.raises(ConfigError) as err:
        load_config(Login, {"password": "hunter2-is-secret"}, where="vault")
    assert "hunter2-is-secret" not in err.value.render()
    assert "password" in err.value.render()


def test_a_bad_line_of_the_bridge_token_file_is_not_echoed(tmp_path):
    from nodes.bridge import BridgeParams, load_tokens
    from plem_runtime.errors import ConfigError

    tokens = tmp_path / "tokens"
    tokens.write_text("# role after the token\noperator s3cret-token-value\n")  # swapped
    with pytest.raises(ConfigError) as err:
        load_tokens(BridgeParams(token_file=str(tokens)))
    text = err.value.render()
    assert "s3cret-token-value" not in text and "line 2" in text, text
