"""nerfstudio's viewer started and stopped for the viewer tests and tools/viewer_screenshot.py: a free port, and a
stop that waits for the render threads, so that the process can exit cleanly."""

from __future__ import annotations

import socket
import threading

RENDER_STOP_S = 120.0
"""Bound of the wait for a render in progress to notice it is interrupted (one Python line of the renderer; a
loaded machine is slow)."""


def free_port() -> int:
    """A TCP port of localhost that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def stop_viewer(viewer, timeout_s: float = RENDER_STOP_S) -> None:
    """Stop nerfstudio's ``Viewer``: its viser server, then its render threads (one per browser that connected; a
    render in progress is interrupted), joined. A render thread left inside torch when Python exits aborts the
    process ("terminate called without an active exception", signal 6). Raises RuntimeError when one is still
    running after ``timeout_s``."""
    from nerfstudio.viewer.render_state_machine import RenderStateMachine

    viewer.viser_server.stop()
    # A disconnecting browser's thread leaves viewer.render_statemachines but runs on: find them all.
    threads = [t for t in threading.enumerate() if isinstance(t, RenderStateMachine) and t.viewer is viewer]
    for thread in threads:
        thread.running = False
        thread.interrupt_render_flag = True  # the renderer's trace raises at its next line: no full render awaited
        thread.render_trigger.set()
    for thread in threads:
        thread.join(timeout_s)
    left = [t.name for t in threads if t.is_alive()]
    if left:
        raise RuntimeError(f"the viewer's render threads {', '.join(left)} did not stop within {timeout_s:.0f} s")
