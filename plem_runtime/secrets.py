"""What counts as a secret, in one place, and what the runtime does with one.

A secret is

- a parameter its component declares secret (the registry entry's ``secret_params``: the AI
  server's ``api_key``), or any parameter, at any depth of a component's parameters (a
  policy's ``params`` inside the AI server's ``policies``), whose name looks like one
  (:data:`SECRET_NAME`: token, secret, password, passphrase, credential, an api key or a
  ``key`` word). A name ending in ``_file``, ``_path`` or ``_dir`` is not: the path to a
  secret is shown, and the file keeps its own permissions (the bridge's ``token_file``);
- an environment variable a component declares (``secret_env``: the bridge's
  PLEM_BRIDGE_TOKEN and PLEM_BRIDGE_READONLY_TOKEN, the AI server's PLEM_AI_API_KEY), or
  any ``PLEM_*`` variable whose name looks like one.

What is done with one:

- shown (the launch log, ``--print``, the journal, error messages): :func:`redact` puts
  :data:`REDACTED` in its place. A component that prints a secret anyway (a plugin's debug
  line) has it masked in the supervisor's output and in its log file (:class:`Masker`), as CI
  systems mask theirs; values shorter than :data:`MIN_MASKED` characters are not masked (they
  would garble every line, and are no secret worth the name);
- on disk: ``plan.json`` holds no secret parameter (:func:`strip`); a component with secret
  parameters of its own reads ``plan.<component>.json``, which holds only its own
  (plem_runtime.launch.launch_folder). Both are 0600 in the 0700 launch folder;
- in the environment: a secret variable reaches only the components that declare it
  (:func:`component_env`); the fork servers hold none (:func:`looks_secret`). Any other
  variable (HF_TOKEN, a cloud key) is the user's, for whatever plugin needs it, and passes
  to every component as before.

Nothing here is a defence against the robot PC's own user: every component runs as that user
and could read its siblings' memory. It keeps a secret out of logs, journals, copies of the
launch folder, other users' reach and the components (and plugins) that have no use for it.
"""

from __future__ import annotations

import re
from typing import Any, Iterable, Mapping

#: A name that looks like a secret's (case-insensitive), anywhere in the name, or ``key`` as
#: a word of it (``key``, ``api_key``, ``private-key``; not ``keyframes`` or ``monkey``).
SECRET_NAME = re.compile(r"token|secret|passw|passphrase|credential|apikey|"
                         r"(?:^|[_\-.])keys?(?:$|[_\-.])", re.IGNORECASE)
#: Names with these endings hold where a secret is, not the secret.
NOT_SECRET_SUFFIXES = ("_file", "_path", "_dir")
#: What a redacted value is shown as.
REDACTED = "***"
#: Shorter values are not masked in output (see the module docstring).
MIN_MASKED = 4
#: The environment variables of the runtime's own namespace, routed by :func:`component_env`.
ENV_PREFIX = "PLEM_"


def looks_secret(name: str) -> bool:
    """Does ``name`` look like a secret's name (the safety net beside the declared names)?"""
    return bool(SECRET_NAME.search(name)) and not name.lower().endswith(NOT_SECRET_SUFFIXES)


def is_secret(name: str, declared: Iterable[str] = ()) -> bool:
    """Is the parameter ``name`` secret: declared so by its component, or named like one?"""
    return name in declared or looks_secret(name)


_DROP = object()


def _walk(value: Any, declared: tuple[str, ...], secret: Any) -> Any:
    """A copy of ``value`` with each secret entry replaced by ``secret(v)`` (or dropped where
    it returns :data:`_DROP`)."""
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if is_secret(str(k), declared) and v not in (None, ""):
                v = secret(v)
                if v is _DROP:
                    continue
            else:
                v = _walk(v, declared, secret)
            out[k] = v
        return out
    if isinstance(value, (list, tuple)):
        return [_walk(v, declared, secret) for v in value]
    return value


def redact(params: Mapping[str, Any], declared: Iterable[str] = ()) -> dict[str, Any]:
    """``params`` as they may be shown: every secret value is :data:`REDACTED`."""
    return _walk(params, tuple(declared), lambda v: REDACTED)


def strip(params: Mapping[str, Any], declared: Iterable[str] = ()) -> dict[str, Any]:
    """``params`` as a component that does not own them may read them: without the secrets
    (left out, not replaced: a placeholder would be read as the value)."""
    return _walk(params, tuple(declared), lambda v: _DROP)


def values(params: Mapping[str, Any], declared: Iterable[str] = ()) -> list[str]:
    """The secret values in ``params`` (as text), for :class:`Masker`."""
    found: list[str] = []
    _walk(params, tuple(declared), lambda v: found.extend(_texts(v)) or v)
    return found


def _texts(value: Any) -> list[str]:
    if isinstance(value, Mapping):
        return [t for v in value.values() for t in _texts(v)]
    if isinstance(value, (list, tuple)):
        return [t for v in value for t in _texts(v)]
    return [str(value)]


def secret_env_names(environ: Mapping[str, str], declared: Iterable[str]) -> set[str]:
    """The secret variables in ``environ``: the declared ones and the ``PLEM_*`` ones that
    look secret."""
    declared = set(declared)
    return {k for k in environ
            if k in declared or (k.startswith(ENV_PREFIX) and looks_secret(k[len(ENV_PREFIX):]))}


def component_env(environ: Mapping[str, str], declared: Mapping[str, Iterable[str]],
                  component: str) -> tuple[dict[str, str], dict[str, str]]:
    """The environment of ``component``, from ``environ`` and every component's declared
    secret variables (component -> names): (what every component may see, the secret
    variables that are its own). A secret variable no component declares reaches none."""
    secret = secret_env_names(environ, (n for names in declared.values() for n in names))
    own = set(declared.get(component, ()))
    shared = {k: v for k, v in environ.items() if k not in secret}
    return shared, {k: environ[k] for k in sorted(secret & own)}


class Masker:
    """Replaces known secret values in a line of output with :data:`REDACTED`."""

    def __init__(self, secrets: Iterable[str] = ()) -> None:
        # the longest first: a secret that contains another is masked whole
        self.secrets = sorted({s for s in secrets if len(s) >= MIN_MASKED}, key=len,
                              reverse=True)

    def __call__(self, line: str) -> str:
        for secret in self.secrets:
            if secret in line:
                line = line.replace(secret, REDACTED)
        return line
