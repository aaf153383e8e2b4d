"""The camera's view in the detail pane: its stored thumbnail (textual-image: sixel or the Terminal
Graphics Protocol where the terminal has one, coloured half blocks otherwise), the registered points
drawn over it; a placeholder when none is stored."""

from __future__ import annotations

import io
import time

from PIL import Image as PILImage
from PIL import ImageDraw
from textual.app import ComposeResult
from textual.containers import Vertical
from textual.widgets import Label, Static
from textual_image.renderable import UnicodeImage
from textual_image.widget import HalfcellImage
from textual_image.widget import Image as AutoImage

from edgeagent.store.records import Thumbnail
from edgeagent.tui.format import age

# Off a terminal (tests, snapshots, pipes) textual-image falls back to uncoloured unicode blocks; a frame
# needs colour, so take half blocks there.
ImageWidget = HalfcellImage if AutoImage._Renderable is UnicodeImage else AutoImage

#: Colour of the overlaid points (bright magenta reads on sky, concrete and soil).
POINT_COLOUR = (255, 0, 255)


def overlay(thumb: Thumbnail, rows: int = 0) -> PILImage.Image:
    """The thumbnail decoded, its points drawn as dots sized for a display ``rows`` cells high (half
    blocks: two image pixels per cell); at a coarse size only an even sample of the points is drawn, so
    that the dots mark where the matches are instead of covering the frame."""
    img = PILImage.open(io.BytesIO(thumb.jpeg)).convert("RGB")
    if thumb.points:
        # Thumbnail pixels per displayed pixel (1 when the display is unknown or finer).
        per = max(1.0, img.size[1] / (2 * rows)) if rows > 0 else 1.0
        r = max(1, round(per / 3))
        keep = max(8, int(img.size[0] * img.size[1] / (per * per) / 30))  # about one dot in 30 displayed pixels
        pts = thumb.points
        if len(pts) > keep:
            pts = tuple(pts[round(i * (len(pts) - 1) / (keep - 1))] for i in range(keep))
        draw = ImageDraw.Draw(img)
        for x, y in pts:
            draw.ellipse((x - r, y - r, x + r, y + r), fill=POINT_COLOUR)
    return img


class ThumbnailView(Vertical):
    """A caption and the image; ``thumbnail`` is what it shows (None: the placeholder)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.thumbnail: Thumbnail | None = None
        self._shown: tuple | None = None

    def compose(self) -> ComposeResult:
        yield Label("", id="thumb-caption")
        yield Static("no frame stored for this camera yet", id="thumb-placeholder")
        yield ImageWidget(id="thumb-image")

    def on_mount(self) -> None:
        self.query_one("#thumb-image").display = False

    def show(self, thumb: Thumbnail | None, now: float, camera: str | None = None) -> None:
        self.thumbnail = thumb
        caption = self.query_one("#thumb-caption", Label)
        image = self.query_one("#thumb-image", ImageWidget)
        placeholder = self.query_one("#thumb-placeholder", Static)
        if thumb is None:
            caption.update(f"view of {camera}" if camera else "view")
            placeholder.update("no frame stored for this camera yet" if camera else "")
            image.display, placeholder.display = False, True
            self._shown = None
            return
        pts = "no points overlaid" if thumb.points is None else f"{len(thumb.points)} registered points overlaid"
        caption.update(f"{thumb.camera} at {time.strftime('%H:%M:%S', time.localtime(thumb.time))} "
                       f"({age(now - thumb.time)} ago) · {thumb.status} · {pts}")
        self._draw_image()
        image.display, placeholder.display = True, False

    def _draw_image(self) -> None:
        thumb = self.thumbnail
        if thumb is None:
            return
        rows = max(0, self.size.height - 1)  # the caption takes one
        if rows == 0:
            return  # before the first layout: on_resize draws it (once, not twice: each image relayouts)
        key = (thumb.camera, thumb.time, thumb.registration_id, rows)
        if key != self._shown:
            self.query_one("#thumb-image", ImageWidget).image = overlay(thumb, rows)
            self._shown = key

    def on_resize(self) -> None:
        # The dots are sized for the rows the image gets: draw them again once the layout knows them.
        self._draw_image()
