"""Which transport a ``--bus`` names, opening it for a node, and the node's port on it.

``--bus mavlink[:ENDPOINT]`` is a MAVLink link (``MavlinkSpec``); anything else a python-can
bus (``hil.links.can.bus.BusSpec``). The runner asks ``open_link(spec, role)`` for an opened link and
the link for its node's ``Port``: nothing above this module knows which transport it has.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from typing import Any, Protocol

import can

from hil.errors import UserError
from hil.links.base import FrameHook, Port
from hil.links.can.bus import BusSpec, open_bus, spec_from_args
from hil.links.mavlink.connections import Endpoint, check_exposure, parse_endpoint
from hil.scenario.config import Scenario

PLANT_ENDPOINT = "udpout:127.0.0.1:14560"  # the vehicle speaks first ...
CONTROLLER_ENDPOINT = "udpin:127.0.0.1:14560"  # ... so that udpin learns where to answer
GCS_ENDPOINT = "udpout:127.0.0.1:14550"  # where QGroundControl and MAVProxy listen by default
ROLES = ("plant", "controller")
ACCEPTS = {"plant": ("actuator_command", "controller_status"), "controller": ("plant_state", "fault_truth")}


@dataclass(frozen=True)
class MavlinkSpec:
    """A MAVLink link: the endpoint given (None: the role's default) and the vehicle's GCS mirror."""

    endpoint: Endpoint | None = None
    gcs: Endpoint | None = field(default_factory=lambda: parse_endpoint(GCS_ENDPOINT))
    insecure: bool = False
    notice: str = ""
    in_process = False  # the plant runs as a process, as over udp
    kernel_filter = True

    def __str__(self) -> str:
        return "mavlink" if self.endpoint is None else f"mavlink:{self.endpoint}"

    def describe(self) -> str:
        gcs = f"gcs {self.gcs}" if self.gcs is not None else "no gcs"
        return f"{self} ({gcs}{', insecure' if self.insecure else ''})"

    def for_role(self, role: str) -> Endpoint:
        """The endpoint a node of ``role`` opens (a ``hil run`` plant gets the counterpart)."""
        if self.endpoint is None:
            return parse_endpoint(PLANT_ENDPOINT if role == "plant" else CONTROLLER_ENDPOINT)
        return self.endpoint

    def plant_side(self) -> MavlinkSpec:
        """The spec a ``hil run`` gives its plant child: the endpoint that talks to the controller's."""
        return MavlinkSpec(
            self.for_role("controller").counterpart() if self.endpoint is not None else None,
            self.gcs,
            self.insecure,
        )

    def cli_args(self) -> list[str]:
        """The ``hil plant`` arguments that open the plant's side of this link in a child process."""
        side = self.plant_side()
        args = ["--bus", str(side)]
        args += ["--gcs", str(side.gcs)] if side.gcs is not None else ["--no-gcs"]
        return args + (["--insecure"] if side.insecure else [])


LinkSpec = BusSpec | MavlinkSpec


def link_spec_from_args(args: argparse.Namespace) -> LinkSpec:
    """The link a command line names (``hil.links.can.busopts.add_bus_arguments``)."""
    kind, _, rest = args.bus.partition(":")
    if kind != "mavlink":
        return spec_from_args(args)
    gcs = (
        None if getattr(args, "no_gcs", False) else parse_endpoint(getattr(args, "gcs", None) or GCS_ENDPOINT)
    )
    return MavlinkSpec(parse_endpoint(rest) if rest else None, gcs, bool(getattr(args, "insecure", False)))


class Link(Protocol):
    """An opened transport for one node."""

    def port(
        self,
        scenario: Scenario,
        role: str,
        lockstep: bool,
        on_frame: FrameHook | None,
        on_event: FrameHook | None,
    ) -> Port: ...
    def shutdown(self) -> None: ...


class CanLink:
    """A python-can bus; every node's port reads the ids of its own kinds (kernel filters)."""

    def __init__(self, spec: BusSpec, bus: Any = None):
        self.spec = spec
        self.bus = bus if bus is not None else open_bus(spec)

    @classmethod
    def wrap(cls, bus: Any, kernel_filter: bool = True) -> CanLink:
        """A link over a python-can bus opened elsewhere (tests, embedding applications)."""
        return cls(BusSpec(str(bus.channel_info), None, kernel_filter=kernel_filter), bus)

    def port(
        self,
        scenario: Scenario,
        role: str,
        lockstep: bool,
        on_frame: FrameHook | None = None,
        on_event: FrameHook | None = None,
    ) -> Port:
        from hil.links.can.port import CanPort

        accepts = ACCEPTS[role]
        return CanPort(
            self.bus,
            accepts=accepts,
            ids=scenario.hil.frame_ids(),
            on_frame=on_frame,
            receive=receive_settings(scenario, lockstep, accepts),
            on_event=on_event,
            dbc_path=scenario.hil.layout,
            kernel_filter=self.spec.kernel_filter,
            timestamps=scenario.hil.bus_timestamps,
        )

    def shutdown(self) -> None:
        try:
            self.bus.shutdown()
        except can.CanError as exc:
            # The device went away first (an slcan device that closed its end: python-can's
            # shutdown writes "C" to it): the run is over either way, its summary still due.
            print(f"hil: warning: closing bus '{self.spec}': {exc}", file=sys.stderr)


def receive_settings(scenario: Scenario, lockstep: bool, kinds: tuple[str, ...]) -> Any:
    """What a CAN node's port refuses: the scenario's counter, plausibility and babbling settings.

    A lockstep sender's longest silence is its re-send interval; a real-time one's is Ts.
    The plausibility rates are judged over the senders' samples: Ts each, in either mode.
    """
    from dataclasses import replace

    from hil.links.can.port import ReceiveSettings

    h = scenario.hil
    period = h.resend_interval if lockstep else scenario.ts
    plausibility = replace(h.plausibility, period=scenario.ts)
    # The copies a lockstep sender may make of one frame: its first copy and every re-send.
    babble = replace(h.babbling, repeats=h.max_resends + 1)
    return ReceiveSettings(h.e2e.sequence(kinds, lockstep, period), plausibility, babble)


class MavlinkLink:
    """A MAVLink endpoint (and, for the vehicle, its ground-station mirror)."""

    def __init__(self, spec: MavlinkSpec, role: str, scenario: Scenario):
        from dataclasses import replace

        from hil.links.mavlink.codec import MavlinkSettings
        from hil.links.mavlink.connections import Pipe

        self.spec = spec
        settings = scenario.mavlink if scenario.mavlink is not None else MavlinkSettings()
        try:  # read once, here: one warning for a key file others can read, one line if unusable
            key = settings.key()
        except ValueError as exc:
            raise UserError(f"{scenario.path}: [mavlink]: {exc}") from None
        self.settings = replace(settings, signing_key=key) if key is not None else settings
        endpoint = spec.for_role(role)
        signed = key is not None
        check_exposure(endpoint, signed, spec.insecure)
        gcs = spec.gcs if role == "plant" else None
        if gcs is not None:
            check_exposure(gcs, signed, spec.insecure)
        self.pipe = Pipe(endpoint)
        try:
            self.gcs = Pipe(gcs) if gcs is not None else None
        except BaseException:
            self.pipe.close()
            raise

    def port(
        self,
        scenario: Scenario,
        role: str,
        lockstep: bool,
        on_frame: FrameHook | None = None,
        on_event: FrameHook | None = None,
    ) -> Port:
        from hil.links.mavlink.port import MavlinkPort

        codec = mavlink_codec(self.settings, role, scenario.ts, lockstep)
        return MavlinkPort(
            self.pipe, codec, ACCEPTS[role], on_frame=on_frame, on_event=on_event, gcs=self.gcs
        )

    def shutdown(self) -> None:
        self.pipe.close()
        if self.gcs is not None:
            self.gcs.close()


def mavlink_codec(settings: Any, role: str, ts: float, lockstep: bool) -> Any:
    """The codec of a node of ``role``, as its port (and a frame replay of it) uses it."""
    from hil.links.mavlink.codec import MavlinkCodec

    return MavlinkCodec(settings, role, ts, lockstep=lockstep, values=ACCEPTS[role])  # type: ignore[arg-type]


def preflight(spec: LinkSpec) -> None:
    """What ``hil.links.can.bus.preflight`` checks of a CAN bus before a plant process starts; MAVLink: nothing."""
    if isinstance(spec, BusSpec):
        from hil.links.can.bus import preflight as can_preflight

        can_preflight(spec)


def open_link(spec: LinkSpec, role: str, scenario: Scenario) -> Link:
    """Open ``spec`` for a node of ``role`` ("plant" or "controller")."""
    if isinstance(spec, MavlinkSpec):
        return MavlinkLink(spec, role, scenario)
    return CanLink(spec)
