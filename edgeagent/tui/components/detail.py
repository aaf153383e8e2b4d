"""The detail pane of the selected camera: last registration, sparklines, the survey image used."""

from __future__ import annotations

from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import Label, Sparkline, Static

from edgeagent.store.read import CameraRow, RegistrationPoint
from edgeagent.tui.format import age, dash, degrees, metres, num


def detail_lines(c: CameraRow) -> list[str]:
    """The metric lines of the pane (also printed by ``edgeagent status`` for one camera)."""
    lines = [f"{c.name} ({c.mount}) · stream {c.state or dash} · {num(c.fps, '{:.1f}')} fps · "
             f"last frame {age(c.last_frame_age_s)} ago · {c.reconnects} reconnects"]
    if c.last_error:
        lines.append(f"last stream error: {c.last_error}")
    if c.reg_status is None:
        lines.append("no registration yet")
        return lines
    lines.append(f"last registration {age(c.reg_age_s)} ago: {c.reg_status} by {c.reg_method}"
                 + (f" ({c.reg_reason})" if c.reg_reason else ""))
    if c.simulated:
        lines.append("simulated pointmap (synthetic site, not a network)")
    lines.append(f"survey image {c.survey_image or dash}")
    lines.append(f"matches {num(c.n_matches, '{:d}')} · pairs {num(c.n_pairs, '{:d}')} · inliers "
                 f"{num(c.n_inliers, '{:d}')} ({num(c.inlier_ratio, '{:.0%}')}) · RMSE {metres(c.inlier_rmse_m)}")
    lines.append(f"scale {num(c.scale, '{:.4f}')} ± {num(c.scale_spread, '{:.3f}')} · drift "
                 f"{metres(c.drift_m)} / {degrees(c.drift_deg)}")
    if c.centre is not None:
        x, y, z = c.centre
        ypr = c.yaw_pitch_roll_deg
        lines.append(f"centre ({x:.2f}, {y:.2f}, {z:.2f}) m" + (
            f" · yaw {ypr[0]:.1f}° pitch {ypr[1]:.1f}° roll {ypr[2]:.1f}°" if ypr and None not in ypr else ""))
    if c.timings_ms:
        lines.append("timings " + " · ".join(f"{k} {v:.0f} ms" for k, v in c.timings_ms.items()))
    return lines


class CameraDetail(Horizontal):
    """Metrics of the selected camera's last registration (left) and sparklines over its last 50 (right)."""

    def compose(self) -> ComposeResult:
        yield Static("select a camera", id="detail-text")
        with Vertical(id="sparks"):
            yield Label("inlier RMSE (m), last 50", id="rmse-label", classes="spark-label")
            yield Sparkline([], id="rmse-spark")
            yield Label("inliers, last 50", id="inliers-label", classes="spark-label")
            yield Sparkline([], id="inliers-spark")

    def show(self, camera: CameraRow | None, recent: tuple[RegistrationPoint, ...]) -> None:
        text = self.query_one("#detail-text", Static)
        rmse = [p.inlier_rmse_m for p in recent if p.status == "ok" and p.inlier_rmse_m is not None]
        inliers = [float(p.n_inliers or 0) for p in recent]
        if camera is None:
            text.update("no cameras in the database yet")
        else:
            lines = detail_lines(camera)
            body = Text("\n".join(lines[1:]))
            if camera.simulated:
                body.highlight_words(["simulated pointmap"], style="bold")
            text.update(Text.assemble((lines[0], "bold"), "\n", body))
        self.query_one("#rmse-label", Label).update(
            f"inlier RMSE (m), last {len(rmse)} ok: " + (f"{min(rmse):.3f} – {max(rmse):.3f}" if rmse else dash))
        self.query_one("#inliers-label", Label).update(
            f"inliers, last {len(inliers)}: " + (f"{min(inliers):.0f} – {max(inliers):.0f}" if inliers else dash))
        self.query_one("#rmse-spark", Sparkline).data = rmse
        self.query_one("#inliers-spark", Sparkline).data = inliers
