"""Credentials for ``tcps://`` robots: environment, URL user-info or a credentials file.

Secrets never reach a message or a log: :class:`Credentials` hides itself in ``repr``, URLs are
shown through :func:`follower.urls.redact_url`, and a credentials file that group or others
can read is used with a warning (as ssh does), its content never printed.
"""

from __future__ import annotations

import logging
import os
import stat
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

import yaml

from follower.config import Profile
from follower.errors import ConfigError, RobotConnectionError
from follower.urls import redact_url

log = logging.getLogger(__name__)

ENV_USER, ENV_PASSWORD, ENV_TOKEN = "FOLLOWER_NAOQI_USER", "FOLLOWER_NAOQI_PASSWORD", "FOLLOWER_NAOQI_TOKEN"


@dataclass(frozen=True)
class Credentials:
    user: str
    token: str

    def __repr__(self) -> str:  # never show secrets, even in a traceback
        return "Credentials(<hidden>)"


def _warn_if_shared(path: Path) -> None:
    """Warn (like ssh) when group or others may read the file; says the mode, never the content."""
    try:
        mode = path.stat().st_mode
    except OSError:
        return
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        log.warning("robot.credentials_file: %s is accessible by group or others (mode %04o); "
                    "run `chmod 600 %s`", path, stat.S_IMODE(mode), path)


def read_credentials_file(path: Path) -> dict[str, str]:
    """``user``, ``password`` and ``token`` from a YAML file; one-line ConfigError otherwise."""
    _warn_if_shared(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"robot.credentials_file: cannot read {path}: {e.__class__.__name__}") from None
    except yaml.YAMLError:
        raise ConfigError(f"robot.credentials_file: {path} is not YAML (expected user:, password: or token:)") from None
    if not isinstance(data, dict):
        raise ConfigError(f"robot.credentials_file: {path} must map user/password/token to values")
    return {k: str(v) for k, v in data.items() if k in ("user", "password", "token") and v is not None}


def resolve_credentials(url: str, credentials_file: str | None, profile: Profile | None = None,
                        env: dict[str, str] | None = None) -> Credentials | None:
    """Credentials for ``tcps://`` (None for plain ``tcp://``); environment wins over the file."""
    env = os.environ if env is None else env
    parts = urlsplit(url)
    if parts.scheme != "tcps":
        return None
    vals: dict[str, str] = {}
    if credentials_file:
        p = profile.resolve(credentials_file) if profile is not None else Path(credentials_file).expanduser()
        vals.update(read_credentials_file(p))
    if parts.username:
        vals["user"] = parts.username
    if parts.password:
        vals["password"] = parts.password
    for key, name in (("user", ENV_USER), ("password", ENV_PASSWORD), ("token", ENV_TOKEN)):
        if env.get(name):
            vals[key] = env[name]
    secret = vals.get("token") or vals.get("password")
    if not secret:
        raise RobotConnectionError(
            f"{redact_url(url)} needs credentials: set {ENV_USER} and {ENV_PASSWORD} "
            f"(or {ENV_TOKEN}), or robot.credentials_file"
        )
    return Credentials(vals.get("user", "nao"), secret)


class _Authenticator:
    def __init__(self, creds: Credentials) -> None:
        self._creds = creds

    def initialAuthData(self) -> dict[str, str]:  # noqa: N802 (qi's name)
        return {"user": self._creds.user, "token": self._creds.token}


class AuthenticatorFactory:
    """What ``qi.Session.setClientAuthenticatorFactory`` takes."""

    def __init__(self, creds: Credentials) -> None:
        self._creds = creds

    def newAuthenticator(self) -> _Authenticator:  # noqa: N802 (qi's name)
        return _Authenticator(self._creds)


__all__ = ["AuthenticatorFactory", "Credentials", "read_credentials_file", "redact_url", "resolve_credentials"]
