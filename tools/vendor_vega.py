"""Write ``.dvc/plots/offline.html``: DVC's page template with Vega, Vega-Lite and vega-embed inlined.

    python tools/vendor_vega.py [--from DIR]

``dvc plots show`` writes a page that loads these three scripts from a CDN, so it draws nothing without a
network. ``.dvc/config`` points ``plots.html_template`` at the page this script writes, which carries
them inline: the same versions DVC's renderer asks for (:data:`PACKAGES`), taken from the npm registry's
tarballs (their sha256 checked), each with its licence above it. Run it again only to change versions;
the page is committed. ``--from DIR`` reads the tarballs from DIR instead of the registry.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import sys
import tarfile
import urllib.request
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / ".dvc" / "plots" / "offline.html"
REGISTRY = "https://registry.npmjs.org"
#: (package, version, sha256 of its npm tarball, the built script in it): the versions dvc_render's
#: VegaRenderer.SCRIPTS names.
PACKAGES = (
    ("vega", "5.20.2", "d77deab01d6104b1239228720721f93003e60797d2faced7ffdd759fa70f989d", "build/vega.min.js"),
    ("vega-lite", "5.2.0", "f64ca4745f043447ac86b67dc9e9592ec2b85ac8b8dafc35faf970f142463e4b",
     "build/vega-lite.min.js"),
    ("vega-embed", "6.18.2", "93aeee312e92077b0252ef026c0fe0ec8fa430c19825aeada6cd3a6804e68e1b",
     "build/vega-embed.min.js"),
)

PAGE = """<!DOCTYPE html>
<html>
<head>
    {{refresh_tag}}
    <meta charset="utf-8">
    <title>DVC plots</title>
    <!-- Written by tools/vendor_vega.py: the scripts DVC's page would load from a CDN, inline. -->
{scripts}
    <style>
        body {{ font-family: sans-serif; }}
        table {{ border-spacing: 15px; }}
    </style>
</head>
<body>
    {{plot_divs}}
</body>
</html>
"""


def tarball(name: str, version: str, sha256: str, source: Path | None) -> bytes:
    file = f"{name}-{version}.tgz"
    if source is not None:
        data = (source / file).read_bytes()
    else:
        with urllib.request.urlopen(f"{REGISTRY}/{name}/-/{file}", timeout=60) as r:
            data = r.read()
    if hashlib.sha256(data).hexdigest() != sha256:
        sys.exit(f"error: {file}: sha256 {hashlib.sha256(data).hexdigest()}, expected {sha256}")
    return data


def script_block(name: str, version: str, data: bytes, member: str) -> str:
    with tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as tar:
        js = tar.extractfile(f"package/{member}").read().decode()
        licence = tar.extractfile("package/LICENSE").read().decode()
    if "</script" in js or "--" in licence:
        sys.exit(f"error: {name} {version}: cannot be inlined as it is")
    for placeholder in ("{plot_divs}", "{scripts}", "{refresh_tag}"):
        if placeholder in js:  # DVC replaces these in the template
            sys.exit(f"error: {name} {version}: holds DVC's placeholder {placeholder}")
    return f"    <!-- {name} {version} ({REGISTRY}/{name}/-/{name}-{version}.tgz)\n{licence}-->\n    <script>{js}</script>"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--from", dest="source", type=Path, default=None)
    args = ap.parse_args()
    blocks = [script_block(n, v, tarball(n, v, h, args.source), m) for n, v, h, m in PACKAGES]
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(PAGE.format(scripts="\n".join(blocks)))
    print(f"wrote {OUT.relative_to(REPO)} ({OUT.stat().st_size / 1e3:.0f} kB)")


if __name__ == "__main__":
    main()
