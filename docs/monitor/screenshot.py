"""Render a tmux pane (with its colours) to a PNG: how docs/monitor/dashboard.png was made.

    tmux new-session -d -s mon -x 150 -y 50 'oasis monitor --connect tcp/127.0.0.1:7448 --foxglove'
    python docs/monitor/screenshot.py --session mon --out docs/monitor/dashboard.png

``tmux capture-pane -e -p`` prints the pane with its SGR colour sequences; a VT100 emulator
(pyte) turns them back into a character grid with colours, which PIL draws in DejaVu Sans Mono.
"""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

import pyte
from PIL import Image, ImageDraw, ImageFont

PALETTE = {  # xterm-like colours on a dark background
    "black": (30, 30, 30),
    "red": (224, 82, 82),
    "green": (115, 201, 94),
    "brown": (222, 186, 72),
    "yellow": (222, 186, 72),
    "blue": (96, 140, 230),
    "magenta": (200, 110, 210),
    "cyan": (86, 190, 200),
    "white": (215, 215, 215),
    "brightwhite": (255, 255, 255),
    "brightred": (255, 110, 110),
}
BG = (18, 20, 24)
FG = (205, 205, 205)
FONTS = ("/usr/share/fonts/truetype/dejavu/DejaVuSansMono.ttf",)
BOLD_FONTS = ("/usr/share/fonts/truetype/dejavu/DejaVuSansMono-Bold.ttf",)


def _font(paths: tuple[str, ...], size: int) -> ImageFont.ImageFont:
    for p in paths:
        if Path(p).exists():
            return ImageFont.truetype(p, size)
    return ImageFont.load_default()


def _color(name: str, default: tuple[int, int, int]) -> tuple[int, int, int]:
    if name == "default":
        return default
    if len(name) == 6 and all(c in "0123456789abcdef" for c in name.lower()):
        return tuple(int(name[i : i + 2], 16) for i in (0, 2, 4))  # type: ignore[return-value]
    return PALETTE.get(name, default)


def render_ansi(text: str, cols: int, rows: int, size: int = 15) -> Image.Image:
    screen = pyte.Screen(cols, rows)
    stream = pyte.Stream(screen)
    lines = text.rstrip("\n").split("\n")[:rows]
    stream.feed("\r\n".join(lines))  # no newline after the last row: it would scroll the first away
    font, bold = _font(FONTS, size), _font(BOLD_FONTS, size)
    cw = int(round(font.getlength("M")))
    ch = int(size * 1.3)
    img = Image.new("RGB", (cols * cw + 24, rows * ch + 24), BG)
    draw = ImageDraw.Draw(img)
    for y in range(rows):
        line = screen.buffer[y]
        for x in range(cols):
            c = line[x]
            fg, bg = _color(c.fg, FG), _color(c.bg, BG)
            if c.reverse:
                fg, bg = (bg if c.bg != "default" else BG), (fg if c.fg != "default" else FG)
            if c.bold and c.fg == "white":
                fg = PALETTE["brightwhite"]
            px, py = 12 + x * cw, 12 + y * ch
            if bg != BG:
                draw.rectangle([px, py, px + cw, py + ch], fill=bg)
            if c.data.strip():
                draw.text((px, py + 2), c.data, font=bold if c.bold else font, fill=fg)
    used = max((y for y in range(rows) if any(screen.buffer[y][x].data.strip() for x in range(cols))), default=rows - 1)
    return img.crop((0, 0, img.width, 12 + (used + 1) * ch + 12))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--session", required=True, help="tmux target (session or pane)")
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("--ansi-out", default=None, help="also keep the raw capture here")
    args = ap.parse_args()
    size = subprocess.run(
        ["tmux", "display", "-p", "-t", args.session, "#{pane_width} #{pane_height}"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    cols, rows = int(size[0]), int(size[1])
    text = subprocess.run(
        ["tmux", "capture-pane", "-e", "-p", "-t", args.session], capture_output=True, text=True, check=True
    ).stdout
    if args.ansi_out:
        Path(args.ansi_out).write_text(text)
    render_ansi(text, cols, rows).save(args.out)
    print(f"{args.out}: {cols}x{rows} characters")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
