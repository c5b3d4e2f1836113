"""The client side of the MAVLink mission microservice (https://mavlink.io/en/services/mission.html), mission
type MISSION only.

Upload: MISSION_COUNT; each MISSION_REQUEST_INT (or legacy MISSION_REQUEST) seq is answered with
MISSION_ITEM_INT seq, re-requests included; MISSION_ACK ends it (ACCEPTED once the last item was sent; any other
result raises MissionError with its MAV_MISSION_RESULT name). If nothing arrives for `timeout` s, the last
message is sent again (at most `retries` times), then MissionTimeout.
Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT per seq (repeated on timeout) ->
MISSION_ITEM_INT; our MISSION_ACK ACCEPTED ends it. Clear: MISSION_CLEAR_ALL -> MISSION_ACK.
set_current: MISSION_SET_CURRENT -> MISSION_CURRENT with that seq.

Items are `sim_bridge.mavlink.mission.MissionItem` (frozen dataclass; x, y as MISSION_ITEM_INT carries them:
degE7 for global frames, metres * 1e4 for MAV_FRAME_LOCAL_NED; z in metres). Upload renumbers seq 0..n-1.
"""

from __future__ import annotations

from dataclasses import replace

from gcs.link import Link, M, result_name
from gcs.mission_items import MissionItem

__all__ = ["MissionClient", "MissionError", "MissionItem", "MissionTimeout"]
MISSION = M.MAV_MISSION_TYPE_MISSION


class MissionError(RuntimeError):
    """The vehicle ended a transfer with a MAV_MISSION_RESULT other than ACCEPTED (or it went wrong here)."""

    def __init__(self, what: str, result: int | None = None, detail: str = ""):
        self.result = result
        self.result_name = result_name("MAV_MISSION_RESULT", result) if result is not None else None
        msg = what + (f": {self.result_name}" if self.result_name else "") + (f" ({detail})" if detail else "")
        super().__init__(msg)


class MissionTimeout(MissionError, TimeoutError):
    pass


class MissionClient:
    """Missions of one component of one vehicle."""

    def __init__(self, link: Link, target_sysid: int, target_compid: int = 1):
        self.link = link
        self.target_sysid = int(target_sysid)
        self.target_compid = int(target_compid)
        self.stats = {"uploads": 0, "downloads": 0, "resent": 0, "rerequests": 0}

    def _mine(self, m) -> bool:
        return (getattr(m, "target_system", 0) in (0, self.link.sysid)
                and int(getattr(m, "mission_type", MISSION)) == MISSION)

    def _expect(self, types):
        return self.link.expect(types, self._mine, sysid=self.target_sysid, compid=self.target_compid)

    # --- upload -----------------------------------------------------------------------------------------------
    def upload(self, items: list[MissionItem], *, timeout: float = 1.5, retries: int = 5) -> None:
        items = [replace(it, seq=i) for i, it in enumerate(items)]
        if len(items) > 65535:
            raise ValueError("a mission holds at most 65535 items")
        if not items:
            self.clear(timeout=timeout, retries=retries)
            return
        ts, tc = self.target_sysid, self.target_compid
        count_msg = M.MAVLink_mission_count_message(ts, tc, len(items), MISSION)
        last = count_msg
        sent_max = -1
        tries = 0
        with self._expect(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")) as exp:
            self.link.send(count_msg)
            while True:
                msg = exp.wait(timeout)
                if msg is None:
                    tries += 1
                    if tries > retries:
                        raise MissionTimeout(f"mission upload: no answer after item {sent_max} "
                                             f"({retries + 1} tries of {timeout:g} s)")
                    self.stats["resent"] += 1
                    self.link.send(last)
                    continue
                tries = 0
                if msg.get_type() == "MISSION_ACK":
                    if msg.type == M.MAV_MISSION_ACCEPTED and sent_max == len(items) - 1:
                        self.stats["uploads"] += 1
                        return
                    if msg.type == M.MAV_MISSION_ACCEPTED:
                        continue       # a stale ACK of an earlier transfer
                    raise MissionError(f"mission upload refused at item {max(sent_max, 0)}", int(msg.type))
                seq = int(msg.seq)
                if not 0 <= seq < len(items):
                    self.link.send(M.MAVLink_mission_ack_message(ts, tc, M.MAV_MISSION_INVALID_SEQUENCE, MISSION))
                    raise MissionError(f"mission upload: vehicle requested item {seq} of {len(items)}",
                                       M.MAV_MISSION_INVALID_SEQUENCE)
                if seq <= sent_max:
                    self.stats["rerequests"] += 1
                it = items[seq]
                last = M.MAVLink_mission_item_int_message(
                    ts, tc, seq, it.frame, it.command, 0, int(it.autocontinue), it.param1, it.param2, it.param3,
                    it.param4, int(it.x), int(it.y), float(it.z), MISSION)
                self.link.send(last)
                sent_max = max(sent_max, seq)

    # --- download ---------------------------------------------------------------------------------------------
    def download(self, *, timeout: float = 1.0, retries: int = 5) -> list[MissionItem]:
        ts, tc = self.target_sysid, self.target_compid
        with self._expect(("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ACK")) as exp:
            count = None
            req = M.MAVLink_mission_request_list_message(ts, tc, MISSION)
            for _ in range(retries + 1):
                self.link.send(req)
                end = self.link.clock.now() + timeout
                while count is None:
                    msg = exp.wait_until(end)
                    if msg is None:
                        break
                    if msg.get_type() == "MISSION_COUNT":
                        count = int(msg.count)
                if count is not None:
                    break
                self.stats["resent"] += 1
            if count is None:
                raise MissionTimeout("mission download: no MISSION_COUNT")
            items: list[MissionItem] = []
            for seq in range(count):
                item = None
                for _ in range(retries + 1):
                    self.link.send(M.MAVLink_mission_request_int_message(ts, tc, seq, MISSION))
                    end = self.link.clock.now() + timeout
                    while True:
                        msg = exp.wait_until(end)
                        if msg is None:
                            break
                        kind = msg.get_type()
                        if kind == "MISSION_ITEM_INT" and int(msg.seq) == seq:
                            item = MissionItem(seq, int(msg.frame), int(msg.command), float(msg.param1),
                                               float(msg.param2), float(msg.param3), float(msg.param4), int(msg.x),
                                               int(msg.y), float(msg.z), bool(msg.autocontinue))
                            break
                        if kind == "MISSION_ACK" and msg.type != M.MAV_MISSION_ACCEPTED:
                            raise MissionError(f"mission download refused at item {seq}", int(msg.type))
                    if item is not None:
                        break
                    self.stats["resent"] += 1
                if item is None:
                    raise MissionTimeout(f"mission download: no item {seq} of {count}")
                items.append(item)
            self.link.send(M.MAVLink_mission_ack_message(ts, tc, M.MAV_MISSION_ACCEPTED, MISSION))
        self.stats["downloads"] += 1
        return items

    # --- clear, current --------------------------------------------------------------------------------------
    def clear(self, *, timeout: float = 1.0, retries: int = 3) -> None:
        ts, tc = self.target_sysid, self.target_compid
        with self._expect("MISSION_ACK") as exp:
            for _ in range(retries + 1):
                self.link.send(M.MAVLink_mission_clear_all_message(ts, tc, MISSION))
                msg = exp.wait(timeout)
                if msg is None:
                    continue
                if msg.type != M.MAV_MISSION_ACCEPTED:
                    raise MissionError("mission clear refused", int(msg.type))
                return
        raise MissionTimeout("mission clear: no MISSION_ACK")

    def set_current(self, seq: int, *, timeout: float = 1.0, retries: int = 3) -> None:
        ts, tc = self.target_sysid, self.target_compid
        seq = int(seq)
        with self.link.expect("MISSION_CURRENT", sysid=ts) as exp, self.link.texts(ts) as texts:
            for _ in range(retries + 1):
                self.link.send(M.MAVLink_mission_set_current_message(ts, tc, seq))
                end = self.link.clock.now() + timeout
                while True:
                    msg = exp.wait_until(end)
                    if msg is None:
                        break
                    if int(msg.seq) == seq:
                        return
                    total = getattr(msg, "total", 0)
                    if total and total != 65535 and not 0 <= seq < total:
                        st = texts.wait(0.3, contains="MISSION_SET_CURRENT")
                        raise MissionError(f"set_current({seq}): the mission has {total} items",
                                           detail=st.text if st else "")
        raise MissionTimeout(f"set_current({seq}): no MISSION_CURRENT with that item")
