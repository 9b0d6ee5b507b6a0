"""What ``PlaceMatchEnv.render()`` draws and where: the three-panel picture of a decision
(test frame | chosen reference frame | true reference frame) and the pygame window of
``render_mode="human"``. Used by :mod:`placeenv.env` only.
"""
from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from typing import Any

import numpy as np

from .referencemap import ReferenceMap

#: render() enlarges smaller frames to at least this height
RENDER_MIN_HEIGHT = 240


def decision_panels(refmap: ReferenceMap, test: Mapping[str, Any], j: int, decision: Mapping[str, Any] | None,
                    test_image: np.ndarray, frame_shape: tuple[int, ...]) -> np.ndarray:
    """``(H', 3 W', 3)`` RGB: test frame ``j`` (``test_image``), the reference frame that
    ``decision`` chose (blank before the first answer or when abstaining) and the true
    one, each labelled; frames lower than :data:`RENDER_MIN_HEIGHT` are enlarged."""
    import cv2

    t, d = test, decision
    h, w = frame_shape[:2]
    # small frames are enlarged (nearest neighbour) so that the labels stay legible
    up = max(1, int(np.ceil(RENDER_MIN_HEIGHT / h)))

    h, w = h * up, w * up

    def panel(img: np.ndarray) -> np.ndarray:
        return cv2.resize(img, (w, h), interpolation=cv2.INTER_NEAREST) if up > 1 else img.copy()

    blank = np.full((h, w, 3), 40, np.uint8)
    test_panel = panel(test_image)
    if d is not None and d["reference"] >= 0:
        ref = d["reference"]
        chosen = panel(refmap.frame(ref, d["frame"]))
    else:
        ref, chosen = int(np.argmin(t["truth_error"][j])), blank.copy()
    true_frame = int(t["truth_frame"][j, ref])
    true_panel = panel(refmap.frame(ref, true_frame))

    scale = h / 480
    thick = max(1, int(round(scale * 2)))

    def label(img: np.ndarray, lines: list[str], colour: tuple[int, int, int] = (255, 255, 255)) -> np.ndarray:
        step = int(22 * scale) + 4
        cv2.rectangle(img, (0, 0), (w, step * len(lines) + 4), (0, 0, 0), -1)
        for k, text in enumerate(lines):
            cv2.putText(img, text, (4, step * (k + 1)), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, thick, cv2.LINE_AA)
        return img

    label(test_panel, [f"test {t['run'].name} #{j}", f"s = {t['s'][j]:.1f} m"])
    if d is None:
        label(chosen, ["no answer yet"])
    elif d["reference"] < 0:
        label(chosen, ["abstained", d["outcome"]], (200, 200, 200))
    else:
        colour = (80, 255, 80) if d["correct"] else (255, 80, 80)
        verb = "guess (abstained)" if d["abstain"] else "chosen"
        label(chosen, [f"{verb} {refmap.names[ref]} #{d['frame']}", f"error {d['error_m']:.1f} m  {d['outcome']}"], colour)
    label(true_panel, [f"true {refmap.names[ref]} #{true_frame}", f"off by {t['truth_error'][j, ref]:.1f} m"])
    return np.concatenate([test_panel, chosen, true_panel], axis=1)


def show(window: Any, clock: Any, frame: np.ndarray, fps: int) -> tuple[Any, Any]:
    """Draw ``frame`` in the pygame ``window`` (opened or resized to fit); returns ``(window, clock)``."""
    import pygame

    h, w = frame.shape[:2]
    if window is None:
        pygame.display.init()
        pygame.display.set_caption("PlaceMatch-v0")
        window = pygame.display.set_mode((w, h))
        clock = pygame.time.Clock()
    elif window.get_size() != (w, h):
        window = pygame.display.set_mode((w, h))
    window.blit(pygame.surfarray.make_surface(np.ascontiguousarray(frame.swapaxes(0, 1))), (0, 0))
    pygame.event.pump()
    pygame.display.flip()
    clock.tick(fps)
    return window, clock


#: set once the hidden-window fallback has been announced (one warning per process)
_HIDDEN_WINDOW_WARNED = False


def check_display() -> None:
    """render_mode="human" needs somewhere to draw: pygame, and a display or a hidden window.

    Without a display (headless Linux: DISPLAY and WAYLAND_DISPLAY unset) the window is
    drawn off screen (SDL's "dummy" driver, a window in memory) with one warning, rather
    than an error. Not SDL's "offscreen" driver: it runs on EGL, and closing its window
    terminates the process's EGL display, under pyrender's context too (every later frame
    the scenes render failed with a GLError in eglMakeCurrent). Gymnasium's ``check_env`` makes every declared render
    mode, and CartPole or highway-env pass it headless the same way. Without pygame the
    constructor fails before any work, naming it.
    """
    global _HIDDEN_WINDOW_WARNED
    try:
        import pygame  # noqa: F401  (highway-env brings it)
    except ImportError as e:
        raise ValueError(f"render_mode 'human' needs pygame ({e}); use render_mode='rgb_array'") from e
    if os.environ.get("SDL_VIDEODRIVER") in ("dummy", "offscreen"):
        return  # a hidden window, on purpose
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        # SDL reads the driver when the display is initialised (at the first reset), so
        # this choice holds for that window; a user's own SDL_VIDEODRIVER is never replaced
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        if not _HIDDEN_WINDOW_WARNED:
            _HIDDEN_WINDOW_WARNED = True
            from gymnasium import logger

            logger.warn("render_mode 'human': no display (DISPLAY and WAYLAND_DISPLAY are unset), so the window is "
                        "hidden (SDL_VIDEODRIVER=dummy); use render_mode='rgb_array' for the picture itself")


__all__ = ["RENDER_MIN_HEIGHT", "decision_panels", "show", "check_display"]
