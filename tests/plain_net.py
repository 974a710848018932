"""Build tiny SUMO networks from plain XML for tests."""

from __future__ import annotations

from pathlib import Path

from cosim.network import build_from_plain


def build_plain(
    out: Path,
    nodes: dict[str, tuple[float, float]],
    edges: list[dict[str, object]],
) -> Path:
    """Write nodes and edges as plain XML, build with netconvert; return the net path."""
    out.mkdir(parents=True, exist_ok=True)
    node_lines = [
        f'  <node id="{k}" x="{x}" y="{y}" type="priority"/>' for k, (x, y) in nodes.items()
    ]
    edge_lines = [
        "  <edge " + " ".join(f'{key}="{value}"' for key, value in edge.items()) + "/>"
        for edge in edges
    ]
    nod = out / "test.nod.xml"
    edg = out / "test.edg.xml"
    nod.write_text("<nodes>\n" + "\n".join(node_lines) + "\n</nodes>\n")
    edg.write_text("<edges>\n" + "\n".join(edge_lines) + "\n</edges>\n")
    build_from_plain(nod, edg, out / "net")
    return out / "net" / "network.net.xml.gz"
