"""Progress lines: counts, rate and ETA; plain lines off a TTY; nothing when quiet."""

import io

from prs_jax.progress import Progress, track


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class TTY(io.StringIO):
    def isatty(self):
        return True


def test_plain_lines_when_not_a_tty():
    out, clock = io.StringIO(), FakeClock()
    with Progress(8, "priors", stream=out, clock=clock, unit=" batches") as bar:
        for _ in range(8):
            clock.t += 0.5
            bar.update()
    lines = out.getvalue().strip().splitlines()
    assert lines[0] == "priors: 0/8 batches ..."
    assert lines[-1].startswith("priors 8/8 batches [####################] 2.0/s ETA 0s")
    assert lines[-1].endswith("done")
    assert "\r" not in out.getvalue()
    assert 3 <= len(lines) <= 6          # start, a few quarter marks, end: not one per update
    assert any("ETA 2s" in ln for ln in lines[1:-1])   # at 4/8 after 2 s, 4 left at 2/s


def test_tty_redraws_one_line_and_quiet_prints_nothing():
    tty = TTY()
    for _ in track(range(3), 3, "flips", stream=tty):
        pass
    text = tty.getvalue()
    assert text.count("\r") == 4 and text.endswith("\n") and "flips 3/3" in text
    quiet = io.StringIO()
    for _ in track(range(3), 3, "flips", stream=quiet, enabled=False):
        pass
    assert quiet.getvalue() == ""


def test_slow_steps_get_a_line_every_interval():
    out, clock = io.StringIO(), FakeClock()
    with Progress(1000, "data", stream=out, clock=clock, plain_every=30.0) as bar:
        for _ in range(200):          # 20 % of the work, 40 s per item: a line every 30 s
            clock.t += 40.0
            bar.update()
    lines = out.getvalue().strip().splitlines()
    assert len(lines) >= 150 and "ETA" in lines[1]
