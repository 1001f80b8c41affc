"""What a node takes from its CAN bus besides frames: its acceptance filter, the kernel's
receive timestamp where the bus has one, and the classes of the error frames it reports.

- **Acceptance filters.** Each node program opens its bus with ``can_filters``
  for the identifiers it reads (:func:`acceptance_filters`), as an MCU sets its
  CAN controller's acceptance filter.  On SocketCAN the kernel applies them
  (``CAN_RAW_FILTER``: a frame for no one here never wakes the node); on every
  other bus python-can applies the same filters in software, so a node sees the
  same frames on every bus.  The filters name the 11 identifier bits without
  "extended", so a 29-bit frame carrying a node's bits still reaches the node
  and is dropped and counted there (``dropped["extended"]``), as on any bus.
  Error frames pass every filter (python-can's SocketCAN bus asks the kernel
  for all of them).
- **Receive timestamps.** python-can's SocketCAN bus stamps each frame with the
  kernel's receive time (``SO_TIMESTAMPNS``, on the wall clock): the moment
  the frame reached the socket, not the moment the node got round to reading
  it.  :func:`kernel_stamped` says whether a bus does; other buses' stamps are
  the sender's or the server's, so there the node stamps arrival itself.
- **Error frames.** A CAN controller reports bus errors, error-passive and
  bus-off as error frames (``linux/can/error.h``: the class in the identifier
  bits); :func:`error_classes` names them, for counting.
"""

from __future__ import annotations

import can

import dbc
from host.interfaces.faultspec import RX_IDS

FILTER_IDS: dict[str, tuple[int, ...]] = {
    "plant": (*RX_IDS["plant"], dbc.EXPERIMENT_ID, dbc.EXPERIMENT_INFO_ID),
    "firmware": (
        *RX_IDS["firmware"],
        dbc.EXCITATION_ID,
        dbc.EXPERIMENT_INFO_ID,
        dbc.XCP_MASTER_ID,
    ),
    "host": (*RX_IDS["host"], dbc.PLANT_FEEDBACK_ID),
}
"""The identifiers each node program reads: what it uses (:data:`RX_IDS`), the host's
experiment frames the plant takes its payload from and the firmware checks its scenario
against, the excitation and XCP requests the firmware answers, the feedback the host
watches."""

STANDARD_MASK = 0x7FF

ERROR_CLASSES: dict[int, str] = {
    0x001: "tx_timeout",
    0x002: "lost_arbitration",
    0x004: "controller",
    0x008: "protocol",
    0x010: "transceiver",
    0x020: "no_ack",
    0x040: "bus_off",
    0x080: "bus_error",
    0x100: "restarted",
}
"""Error classes of a SocketCAN error frame (``CAN_ERR_*`` in ``linux/can/error.h``): bits
of its identifier."""


def acceptance_filters(node: str) -> list[dict[str, int]]:
    """python-can ``can_filters`` passing exactly ``node``'s identifiers (:data:`FILTER_IDS`)."""
    return [{"can_id": can_id, "can_mask": STANDARD_MASK} for can_id in FILTER_IDS[node]]


def kernel_stamped(bus: can.BusABC) -> bool:
    """True if ``bus`` stamps each frame with the kernel's receive time (python-can's
    SocketCAN bus), on the wall clock."""
    return type(bus).__module__.startswith("can.interfaces.socketcan")


def error_classes(msg: can.Message) -> list[str]:
    """The classes an error frame reports (``[]`` for a frame that is not one; ``other``
    for an error frame with no known class bit)."""
    if not msg.is_error_frame:
        return []
    found = [name for bit, name in ERROR_CLASSES.items() if msg.arbitration_id & bit]
    return found or ["other"]
