"""Zenoh session settings as a pydantic model, turned into a ``zenoh.Config``.

Defaults keep everything on this machine: peer mode, explicit endpoints on 127.0.0.1, multicast
scouting off. TLS and user/password authentication are for links outside a trusted LAN. Zenoh
reports neither a TLS nor an authentication failure at ``open()`` (the session simply has no
peers), so :func:`peers` lets callers check and say so.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import zenoh
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

_SCHEMES = ("tcp/", "udp/", "tls/", "quic/", "unixsock-stream/", "ws/")


class TlsConfig(BaseModel):
    """TLS for ``tls/`` endpoints. ``root_ca`` verifies the other side; ``cert``/``key`` are
    this side's certificate (needed to listen, and to connect when ``mtls`` is on)."""

    model_config = ConfigDict(extra="forbid")
    root_ca: str = Field(description="PEM file of the CA that signed the other side")
    cert: str | None = Field(None, description="PEM certificate of this side")
    key: str | None = Field(None, description="PEM private key of this side")
    mtls: bool = Field(False, description="mutual TLS: both sides present certificates (set it "
                       "on both)")
    verify_name: bool = Field(True, description="check the server name against its certificate")

    @model_validator(mode="after")
    def _pair(self) -> TlsConfig:
        if (self.cert is None) != (self.key is None):
            raise ValueError("tls: give both cert and key, or neither")
        if self.mtls and self.cert is None:
            raise ValueError("tls.mtls needs this side's cert and key")
        return self


class AuthConfig(BaseModel):
    """User/password authentication: ``user``/``password`` are presented to the other side,
    ``dictionary_file`` (lines ``user:password``) lists whom a listening side accepts."""

    model_config = ConfigDict(extra="forbid")
    user: str | None = None
    password: str | None = None
    dictionary_file: str | None = None

    @model_validator(mode="after")
    def _pair(self) -> AuthConfig:
        if (self.user is None) != (self.password is None):
            raise ValueError("auth: give both user and password, or neither")
        if self.user is None and self.dictionary_file is None:
            raise ValueError("auth: give user/password, a dictionary_file, or both")
        return self


class SessionConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    mode: Literal["peer", "client"] = Field("peer", description="client mode needs a router")
    listen: list[str] = Field(default_factory=list, description="endpoints to listen on, e.g. "
                              "tcp/127.0.0.1:7447 or tls/0.0.0.0:7447")
    connect: list[str] = Field(default_factory=list, description="endpoints to connect to")
    scouting: bool = Field(False, description="multicast scouting (finds peers on the LAN)")
    shared_memory: bool = Field(True, description="shared memory between local processes")
    lease_s: float | None = Field(None, gt=0, description="this side's link lease: the other "
                                  "side drops this session, and its liveliness tokens, after "
                                  "hearing nothing for this long. Set it on a publisher to have "
                                  "a hung camera noticed sooner (Zenoh's default is 10 s)")
    exit_on_connect_failure: bool = Field(False, description="fail at open() when a connect "
                                          "endpoint is unreachable (else retry silently)")
    tls: TlsConfig | None = None
    auth: AuthConfig | None = None
    extra: dict[str, Any] = Field(default_factory=dict, description="raw Zenoh config keys "
                                  "(path -> value), applied last")

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        for ep in v:
            if not ep.startswith(_SCHEMES):
                raise ValueError(f"endpoint {ep!r} must start with one of {', '.join(_SCHEMES)}")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> SessionConfig:
        if any(ep.startswith(("tls/", "quic/")) for ep in self.listen + self.connect) \
                and self.tls is None:
            raise ValueError("tls/ and quic/ endpoints need a `tls:` section (root_ca, and cert/"
                             "key to listen)")
        if self.tls is not None and any(ep.startswith("tls/") for ep in self.listen) \
                and self.tls.cert is None:
            raise ValueError("listening on a tls/ endpoint needs tls.cert and tls.key")
        if self.mode == "client" and not self.connect:
            raise ValueError("client mode needs `connect:` endpoints (a router's)")
        if not (self.listen or self.connect or self.scouting):
            raise ValueError("no listen or connect endpoints and scouting off: this session "
                             "could never reach anyone")
        return self

    def entries(self, resolve: Callable[[str], Path] = Path) -> dict[str, Any]:
        """The Zenoh config keys this model sets (path -> value); files are resolved."""
        out: dict[str, Any] = {
            "mode": self.mode,
            "listen/endpoints": self.listen,
            "connect/endpoints": self.connect,
            "scouting/multicast/enabled": self.scouting,
            "transport/shared_memory/enabled": self.shared_memory,
        }
        if self.lease_s is not None:
            out["transport/link/tx/lease"] = round(self.lease_s * 1000)
        if self.exit_on_connect_failure:
            out["connect/exit_on_failure"] = True
        if self.tls is not None:
            t = self.tls
            tls: dict[str, Any] = {"root_ca_certificate": str(resolve(t.root_ca)),
                                   "enable_mtls": t.mtls,
                                   "verify_name_on_connect": t.verify_name}
            if t.cert is not None and t.key is not None:
                cert, key = str(resolve(t.cert)), str(resolve(t.key))
                tls.update(listen_certificate=cert, listen_private_key=key,
                           connect_certificate=cert, connect_private_key=key)
            out["transport/link/tls"] = tls
        if self.auth is not None:
            a = self.auth
            usr: dict[str, Any] = {}
            if a.user is not None:
                usr.update(user=a.user, password=a.password)
            if a.dictionary_file is not None:
                usr["dictionary_file"] = str(resolve(a.dictionary_file))
            out["transport/auth/usrpwd"] = usr
        out.update(self.extra)
        return out

    def check_files(self, resolve: Callable[[str], Path] = Path) -> None:
        """Missing certificate/key/dictionary files fail here, loudly, not silently in Zenoh."""
        paths: list[tuple[str, str | None]] = []
        if self.tls is not None:
            paths += [("tls.root_ca", self.tls.root_ca), ("tls.cert", self.tls.cert),
                      ("tls.key", self.tls.key)]
        if self.auth is not None:
            paths.append(("auth.dictionary_file", self.auth.dictionary_file))
        for name, p in paths:
            if p is not None and not resolve(p).is_file():
                raise FileNotFoundError(f"session {name}: {resolve(p)} does not exist")

    def to_zenoh(self, resolve: Callable[[str], Path] = Path) -> zenoh.Config:
        self.check_files(resolve)
        cfg = zenoh.Config()
        for key, value in self.entries(resolve).items():
            cfg.insert_json5(key, json.dumps(value))
        return cfg


def open_session(cfg: SessionConfig, resolve: Callable[[str], Path] = Path) -> zenoh.Session:
    """Open a session; errors name the endpoints (a port in use is the common one)."""
    try:
        return zenoh.open(cfg.to_zenoh(resolve))
    except zenoh.ZError as e:
        raise ConnectionError(f"zenoh: cannot open a session (listen {cfg.listen}, connect "
                              f"{cfg.connect}): {e}") from e


def peers(session: zenoh.Session) -> int:
    return len(list(session.info.peers_zid())) + len(list(session.info.routers_zid()))
