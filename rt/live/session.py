"""``hilrt run``'s live view: the ``--live``/``--no-live`` overrides, starting the live
process beside the logger, and binding the loop's end of the command mailbox.

The live link is never in the safety path: when the server cannot start (port in use,
TLS files unreadable, no logger rings with ``--no-log``) the run goes on without live
view after one warning line; the loop serves the mailbox between ticks and changes
nothing when no command waits.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from hilrt.rt.core import supervisor as sv
from hilrt.rt.core.console import logger as console_logger
from hilrt.rt.errors import InputError
from hilrt.rt.formats.runconfig import LiveSection, check_live_bind
from hilrt.rt.live import mailbox as mb
from hilrt.rt.live import params as pr
from hilrt.rt.live.loopside import LoopCommands, LoopRefusedError, OutputScale
from hilrt.rt.validate import number

OUTPUT_SCALE_RATE_PER_S = 1.0
"""How fast the loop ramps the live output scale to a new target, 1/s."""


def parse_host_port(text: str, option: str = "--live") -> tuple[str, int]:
    """``HOST:PORT`` (``[v6]:PORT`` too) as (host, port), ``auto`` or ``HOST:auto`` a free
    port (0); InputError naming ``option``."""
    from hilrt.rt.formats.runconfig import LIVE_DEFAULT_HOST

    if text == "auto":
        return LIVE_DEFAULT_HOST, 0
    host, sep, port = text.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if sep and host and port == "auto":
        return host, 0
    if not sep or not host or not port.isdigit():
        raise InputError(None, option, f"must be HOST:PORT, got {text!r}")
    return host, number(int(port), None, option, lo=0, hi=65535, integer=True)


def live_override(cfg, text: str | None, enabled: bool) -> LiveSection:
    """The run config's live section with ``--live HOST:PORT`` / ``--no-live`` applied."""
    live = cfg.live
    if not enabled:
        return dataclasses.replace(live, enabled=False)
    host, port = parse_host_port(text or "")
    check_live_bind(host, live.allow_remote, None, "--live")
    return dataclasses.replace(live, enabled=True, host=host, port=port)


def live_config(cfg, controller_file=None) -> Any:
    """The :class:`~hilrt.rt.live.config.LiveConfig` of a run (TLS files read here).

    ``controller.margins`` is the controller file's design margins as the log's run
    metadata carries them (the same JSON text, ``controller_margins``); "" without. The
    loop's event codes and fault names go along, so the live events read as the log's."""
    from hilrt.rt.core.loop import COUNTER_NAMES, LOOP_EVENT_TYPES, LOOP_FAULT_NAMES
    from hilrt.rt.formats.controller_meta import controller_metadata
    from hilrt.rt.live.config import LiveConfig

    sec = cfg.live
    tls = {}
    for key in ("tls_cert", "tls_key"):
        path: Path | None = getattr(sec, key)
        if path is not None:
            try:
                tls[key] = path.read_bytes()
            except OSError as exc:
                raise InputError(cfg.source, f"live.{key}", f"cannot read {path}: {exc}") from None
    return LiveConfig(
        period_ns=cfg.period_ns,
        host=sec.host,
        port=sec.port,
        rate_hz=min(sec.rate_hz, int(cfg.rate_hz)),
        allow_remote=sec.allow_remote,
        remote_control=sec.remote_control,
        hold_to_run=sec.hold_to_run,
        allowed_origins=tuple(sec.allowed_origins),
        controller_path=str(cfg.controller_path or ""),
        event_types=dict(LOOP_EVENT_TYPES),
        fault_names=dict(LOOP_FAULT_NAMES),
        counter_names=tuple(COUNTER_NAMES),
        info={
            "controller.name": cfg.controller_path.name if cfg.controller_path else "none",
            "controller.margins": controller_metadata(controller_file).get(
                "controller_margins", ""
            ),
            "driver": cfg.driver["name"],
        },
        **tls,
    )


def check_live_port(cfg) -> None:
    """InputError (exit 2, before anything starts) when the run's fixed live port is taken:
    ``hilrt ctl`` would otherwise address the run that holds it."""
    import socket

    sec = cfg.live
    if not sec.enabled or sec.port == 0 or not cfg.log_enabled:
        return
    family = socket.AF_INET6 if ":" in sec.host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((sec.host, sec.port))
        except OSError as exc:
            raise InputError(
                cfg.source,
                "live.port",
                f"{sec.host}:{sec.port} is not free ({exc.strerror}; another run? see "
                "`hilrt ctl list`); live.port: auto or --live auto picks a free port",
            ) from None


def open_live(cfg, log, loop):
    """Start the live process and bind ``loop`` to its mailbox; the LiveHandle, or None
    (live view off, or it could not start: one warning, the run goes on)."""
    say = console_logger("hilrt run")
    if not cfg.live.enabled:
        return None
    if log is None:
        say.warning("live view off: it reads the logger's rings, and logging is off")
        return None
    from hilrt.rt.live import runtime
    from hilrt.rt.live.process import LiveHandle

    try:
        token = runtime.new_token()
        runtime.runtime_dir()  # unsafe folder: no live view rather than a public token
        lcfg = dataclasses.replace(live_config(cfg, loop.parts.controller_file), token=token)
        handle = LiveHandle(
            lcfg,
            log.tick_ring_name,
            log.event_ring_name,
            out_queue=log.side,
        )
    except (RuntimeError, OSError, InputError) as exc:
        say.warning("live view off (the run goes on without it): %s", exc)
        return None
    bind_loop(loop, handle.mailbox, cfg.period_ns * 1e-9)
    host = f"[{cfg.live.host}]" if ":" in cfg.live.host else cfg.live.host
    scheme = "wss" if lcfg.tls_cert else "ws"
    url = f"{scheme}://{host}:{handle.port}"
    handle.registration = runtime.register(
        token, str(cfg.source or ""), str(log.config.output), url
    )
    say.info(
        "live view: %s (process %s; token in %s: control needs ?token=...; viewing does not)%s",
        url,
        handle.pid,
        handle.registration.token_file,
        ", read-only for clients" if handle.cfg.read_only else "",
    )
    return handle


def bind_loop(loop, mailbox: mb.Mailbox, period_s: float) -> LoopCommands:
    """Give ``loop`` its live output scale and the mailbox handlers (between ticks, in
    the loop's thread): arm / disarm / reset_fault go to the supervisor at once (the ack
    is the state reached, refused when the supervisor refuses), reload_controller asks
    for a reload of the run's controller file, ``output_scale`` moves the ramp's target,
    ``excitation.*`` go to the driver (refused when it has none)."""
    sup = loop.supervisor
    scale = OutputScale(period_s, rate_per_s=OUTPUT_SCALE_RATE_PER_S, initial=1.0)

    def request(ev: int):
        def handler(_value: float, _text: str, _client: int) -> float:
            if ev == sv.ARM and loop.parts.controller is None:
                raise LoopRefusedError(mb.REASON_NOT_SUPPORTED)
            outcome = sup.event(cmds.tick, ev)
            if outcome == sv.REFUSED:
                raise LoopRefusedError(mb.REASON_NOT_IN_THIS_STATE)
            return float(sup.state)

        return handler

    def reload(_value: float, text: str, _client: int) -> float:
        path = loop.parts.config.controller_path
        if path is None or Path(text).resolve() != path:
            raise LoopRefusedError(mb.REASON_NOT_SUPPORTED)
        loop.request_reload()
        return 1.0

    def driver_setter(name: str):
        def handler(value: float, _text: str, _client: int) -> float:
            try:
                return float(loop.parts.driver.set_live_parameter(name, value))
            except NotImplementedError:
                raise LoopRefusedError(mb.REASON_NOT_SUPPORTED) from None
            except ValueError:
                raise LoopRefusedError(mb.REASON_OUT_OF_BOUNDS) from None

        return handler

    setters = {
        i: (scale.set if name == "output_scale" else driver_setter(name))
        for i, name in enumerate(pr.LOOP_TARGETS)
    }
    ops = {
        mb.OP_ARM: request(sv.ARM),
        mb.OP_DISARM: request(sv.DISARM),
        mb.OP_RESET_FAULT: request(sv.RESET),
        mb.OP_RELOAD: reload,
    }
    cmds = LoopCommands(mailbox, ops, setters)
    loop.live_commands = cmds
    loop.live_scale = scale
    return cmds
