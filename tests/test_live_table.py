"""``gcs.status.LiveTable``: the live status of ``fleet up`` redrawn in place on a terminal, printed whole
at an interval into a pipe, and never drawn over a log record."""

from __future__ import annotations

import io
import logging

from gcs.status import LiveTable


def test_a_terminal_redraws_the_table_in_place() -> None:
    out = io.StringIO()
    live = LiveTable(out, tty=True, every_s=5.0, lines=lambda: 24)
    live.show("a\nb", 0.0)
    live.show("c\nd\ne", 0.1)  # redrawn at every call, whatever the interval
    live.show("f", 0.2)
    assert out.getvalue() == "a\nb\n" + "\x1b[2F\x1b[J" + "c\nd\ne\n" + "\x1b[3F\x1b[J" + "f\n"


def test_a_pipe_gets_whole_tables_at_the_interval() -> None:
    out = io.StringIO()
    live = LiveTable(out, tty=False, every_s=5.0)
    for t, text in ((0.0, "t0"), (1.0, "t1"), (4.9, "t2"), (5.0, "t3"), (9.9, "t4"), (10.1, "t5")):
        live.show(text, t)
    assert out.getvalue() == "t0\n\nt3\n\nt5\n\n"
    assert "\x1b" not in out.getvalue()


def test_a_log_record_below_the_table_is_not_drawn_over() -> None:
    out = io.StringIO()
    logger = logging.getLogger("test_live_table")
    logger.propagate = False
    handler = logging.StreamHandler(out)
    logger.addHandler(handler)
    try:
        live = LiveTable(out, tty=True, every_s=1.0, lines=lambda: 24)
        handlers = live.watching(logger)
        live.show("a\nb", 0.0)
        logger.warning("agent 3 exited")
        live.show("c\nd", 0.1)  # starts below the record
        live.show("e\nf", 0.2)  # and is then redrawn in place again
        for h in handlers:
            h.removeFilter(live.filter)
        live.show("g\nh", 0.3)
        logger.warning("later")  # no longer watched: the next redraw goes over it
        live.show("i", 0.4)
    finally:
        logger.removeHandler(handler)
    assert out.getvalue() == (
        "a\nb\nagent 3 exited\nc\nd\n\x1b[2F\x1b[Je\nf\n\x1b[2F\x1b[Jg\nh\nlater\n\x1b[2F\x1b[Ji\n"
    )


def test_a_table_taller_than_the_terminal_is_printed_whole_at_the_interval() -> None:
    # The cursor cannot go above the screen's top: 32 helicopters' rows on a 24-line terminal would smear.
    out = io.StringIO()
    rows = [24]
    live = LiveTable(out, tty=True, every_s=5.0, lines=lambda: rows[0])
    tall = "\n".join(f"row {i}" for i in range(30))
    live.show("a\nb", 0.0)
    live.show(tall, 1.0)  # too tall: whole, no escape
    live.show(tall, 2.0)  # and not again before the interval
    live.show(tall, 6.0)
    rows[0] = 40  # the terminal grew: in place again, below the last whole table
    live.show(tall, 7.0)
    live.show("c", 8.0)
    assert out.getvalue() == (
        "a\nb\n" + tall + "\n\n" + tall + "\n\n" + tall + "\n" + "\x1b[30F\x1b[J" + "c\n"
    )
