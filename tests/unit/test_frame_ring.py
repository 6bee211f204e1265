"""The telemetry ring (messages/ring.py): the record is the frame, a reader gets every record
in order or counts what it missed (wrap-around, a reader lapped by the writer, a slot torn
while it was copied), the shared memory is the same in another process, and the loop's
frames read back from the ring encode to the bytes the loop published before the ring."""

from __future__ import annotations

import math
import subprocess
import sys
from typing import Any

import numpy as np
import pytest

from hd2ctl.config import ServiceConfig
from hd2ctl.control.kinematic import wrap_angle
from hd2ctl.control.registry import controller_names
from hd2ctl.link.monitor import LinkState
from hd2ctl.messages import Frame, FrameLink, FrameLoop, RunAction, SetReference, decode, encode
from hd2ctl.messages.ring import FRAME_RECORD, N_VALUES, SLOT, FrameRing, RingReader, record_of
from hd2ctl.robot.impairments import ImpairmentConfig
from hd2ctl.runtime import service as service_module
from hd2ctl.runtime.frames import write_frame
from sim import SimulatedService


def _frame(k: int, *, lost: bool = False) -> Frame:
    return Frame(
        k=k,
        t=k * 0.001,
        state="RUNNING",
        controller="super_twisting_kinematic",
        x=None if lost else (1.0, 2.0, 0.5, 3.0, 4.0, 0.1, 0.2),
        x_used=(1.0, 2.0, 0.5, 3.0, 4.0, 0.1, k * 1e-3),
        xhat=(None, 2.0, 0.5, 3.0, 4.0, 0.1, 0.2),
        e_ident=(0.0,) * 7,
        ref=(0.9, 1.9, 0.6, 0.3, 0.0),
        e_track=(0.1, 0.1, -0.1),
        ref_used=(0.9, 1.9, 0.6, 0.3, 0.0),
        t_used=None,
        chi2_ref=(None, None),
        u=(1.5, -1.5),
        saturated=True,
        lost=lost,
        horizon=3,
        delay_ticks=7,
        action_lag_s=0.0042,
        link=FrameLink("DEGRADED", 0.0011, None, 0.02, 1e-4, 0.0005),
        loop=FrameLoop(1.5e-5, 2),
    )


def test_the_record_layout_is_the_frame_field_for_field_and_round_trips() -> None:
    assert FRAME_RECORD.names is not None
    assert set(FRAME_RECORD.names) - {"link_state", "rtt_s", "loss_down", "loss_up"} - {
        "jitter_s", "age_s", "lateness_s", "missed"
    } == set(Frame.__struct_fields__) - {"link", "loop"}  # fmt: skip
    assert SLOT.itemsize == 8 + FRAME_RECORD.itemsize
    ring = FrameRing.local(8)
    for frame in (_frame(1), _frame(2, lost=True)):
        assert len(record_of(frame)) == N_VALUES
        back = ring.read_frame(ring.write_frame(frame))
        assert back is not None
        assert encode(back) == encode(frame)  # null as NaN in the record: null again
        assert decode(encode(back), Frame) == frame
    # the numpy view reads the same slots
    view = ring.view()
    assert view["seq"][:2].tolist() == [2, 4]  # record n done: 2n + 2
    assert view["frame"]["k"][:2].tolist() == [1, 2]
    assert math.isnan(view["frame"]["x"][1][0])  # lost: NaN in the record, null on the wire


def test_every_controller_name_fits_the_record() -> None:
    width = FRAME_RECORD.fields["controller"][0].itemsize  # type: ignore[index]
    assert max(len(name) for name in controller_names()) <= width


def test_a_reader_gets_every_record_in_order_across_the_wrap() -> None:
    ring = FrameRing.local(8)
    reader = RingReader(ring, start=0)
    got: list[int] = []
    for k in range(30):  # almost four times round, read every 3 writes
        ring.write_frame(_frame(k))
        if k % 3 == 2:
            got += [int(v[0]) for v in reader.poll()]  # type: ignore[call-overload]
    got += [int(v[0]) for v in reader.poll()]  # type: ignore[call-overload]
    assert got == list(range(30)) and reader.missed == 0
    assert ring.read(29 - 8) is None  # overwritten by record 29's neighbour slot... and gone
    assert ring.read_frame(29) is not None and ring.read(30) is None  # not written yet


def test_a_reader_lapped_by_the_writer_resumes_at_the_newest_half_and_counts_the_rest() -> None:
    ring = FrameRing.local(8)
    reader = RingReader(ring, start=0)
    for k in range(25):
        ring.write_frame(_frame(k))
    got = [int(v[0]) for v in reader.poll()]  # type: ignore[call-overload]
    assert got == [21, 22, 23, 24]  # latest wins: the newest slots // 2
    assert reader.missed == 21
    assert reader.poll() == [] and reader.cursor == 25


def test_a_slot_overwritten_while_it_is_copied_is_detected_as_torn() -> None:
    ring = FrameRing.local(4)
    for k in range(4):
        ring.write_frame(_frame(k))
    copy = ring._copy

    def copy_then_lap(off: int) -> bytes:
        data = copy(off)  # the reader has the old bytes ...
        ring.write_frame(_frame(100))  # ... and the writer reuses the slot of record 0
        return data

    ring._copy = copy_then_lap
    assert ring.read(0) is None  # torn: the word changed under the copy
    ring._copy = copy
    assert ring.read(4) is not None and ring.read_frame(4).k == 100  # type: ignore[union-attr]


def test_a_slot_being_written_is_not_read() -> None:
    ring = FrameRing.local(4)
    ring.write_frame(_frame(0))
    ring._word(ring._buf, 64, 2 * 0 + 1)  # record 0's slot, mid-write (odd word)
    assert ring.read(0) is None
    reader = RingReader(ring, start=0)
    assert reader.poll() == [] and reader.missed == 1


def test_the_shared_ring_is_read_in_another_process_and_outlives_its_readers() -> None:
    ring = FrameRing.create(16)
    try:
        for k in range(5):
            ring.write_frame(_frame(k))
        code = (
            "import sys\n"
            "from hd2ctl.messages.ring import FrameRing\n"
            "r = FrameRing.attach(sys.argv[1])\n"
            "print(r.written, r.read_frame(4).k, r.read_frame(4).link.state)\n"
            "r.close()\n"
        )
        for _ in range(2):  # a reader's exit must not unlink it (the resource tracker)
            out = subprocess.run(
                [sys.executable, "-c", code, str(ring.name)],
                capture_output=True, text=True, check=True, timeout=60,
            )  # fmt: skip
            assert out.stdout.split() == ["5", "4", "DEGRADED"], out.stderr
            assert "leaked" not in out.stderr
    finally:
        name = ring.name
        ring.close()
    with pytest.raises(FileNotFoundError):
        FrameRing.attach(str(name))


# --- the loop's frames: the same bytes as the builder before the ring ----------------------
def _wire(values: Any) -> tuple[float, ...]:
    return tuple([round(v, 9) for v in np.asarray(values, dtype=np.float64).tolist()])


def _built_before_the_ring(
    *, k: int, t: float, state: str, out: Any, reference: Any, command: Any, now: float,
    chi2_ref: Any, link_state: str, capture: Any, lateness_s: float, missed: int,
) -> Frame:  # fmt: skip
    """runtime/frames.py's build_frame as it was before the ring (commit 66cdf47)."""
    x = out.x_used
    r = out.ref_used or reference
    e_track = (r.x_r - x[0], r.y_r - x[1], wrap_angle(r.theta_r - x[2]))
    link = {} if capture is None else capture.scalars

    def ref5(q: Any) -> tuple[float, ...]:
        return _wire((q.x_r, q.y_r, q.theta_r, q.v_r, q.omega_r))

    return Frame(
        k=k, t=round(t, 6), state=state, controller=out.controller,
        x=None if out.sample is None else _wire(out.sample), x_used=_wire(x),
        xhat=_wire(out.xhat_sample), e_ident=_wire(out.ident_error), ref=ref5(reference),
        e_track=_wire(e_track), ref_used=ref5(r), t_used=round(out.t_used - now, 6),
        chi2_ref=_wire(chi2_ref), u=_wire(command.u), saturated=command.saturated,
        lost=out.sample is None, horizon=out.horizon, delay_ticks=out.delay_ticks,
        action_lag_s=None if out.action_lag_s is None else round(out.action_lag_s, 6),
        link=FrameLink(
            state=link_state, rtt_s=link.get("rtt_last_s"),
            loss_down=link.get("down_loss_window"), loss_up=link.get("up_loss_window"),
            jitter_s=link.get("jitter_s"), age_s=link.get("age_last_s"),
        ),
        loop=FrameLoop(round(lateness_s, 7), missed),
    )  # fmt: skip


@pytest.mark.parametrize("controller", ["inverse_optimal", "super_twisting"])
def test_the_loops_frames_from_the_ring_encode_as_the_frames_it_built_before(
    monkeypatch: pytest.MonkeyPatch, controller: str
) -> None:
    """A simulated run with lost telemetry (ticks without a sample), a capture of the link,
    a run started and driven: every tick's frame, read back from the ring, is byte for byte
    the frame the loop built and encoded before the ring."""
    pairs: list[tuple[bytes, int]] = []

    def both(ring: FrameRing, **kw: Any) -> int:
        index = write_frame(ring, **kw)
        pairs.append((encode(_built_before_the_ring(**kw)), index))
        return index

    monkeypatch.setattr(service_module, "write_frame", both)
    cfg = ServiceConfig.model_validate(
        {"service": {"period": 0.01, "record": False}, "control": {"controller": controller}}
    )
    sim = SimulatedService(cfg, seed=3)
    sim.run_until(lambda: sim.service.link.monitor.state is LinkState.OK, timeout_s=2.0)
    sim.apply(RunAction("start"))
    sim.apply(SetReference(mode="constant", v=0.3, omega=0.5))
    sim.run(0.5)
    sim.set_impairments(downlink=ImpairmentConfig(loss=0.1))
    sim.run(0.5)
    ring = sim.service.frames
    assert len(pairs) > 100
    assert any(b'"lost":true' in old for old, _ in pairs)
    assert any(b'"rtt_s":null' not in old for old, _ in pairs)  # a capture's figures
    assert any(b'"state":"RUNNING"' in old for old, _ in pairs)
    for old, index in pairs[-ring.slots :]:
        new = ring.read_frame(index)
        assert new is not None and encode(new) == old
