"""Line networks: free point masses joined by tension-only segments, with body attach points.

A network is static (numpy) topology plus per-segment constants; the state equations use it through
dense incidence matrices, so there is no scatter in the right-hand side. Lines follow MODEL.md
Sec. 6:
a line with N lumped masses has N+1 equal segments with A_s = (N+1)^2 A, B_s = (N+1) B,
c_s = (N+1) c (n_parallel lines multiply A, B, c and the mass).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..config import LBM_PER_SLUG, LineSpec, System

LINE_MODELS = ("lumped", "massless")


@dataclass(frozen=True)
class Network:
    """Line network of one stage: free point masses (nodes) joined by tension-only segments.

    Built by :func:`build_network`; static numpy data (equality and hash by identity). Columns of
    ``incidence`` (n_segments, M) are the nodes, then the attach points (M = n_nodes + nA).
    Per-segment arrays have shape (n_segments,): unstretched length ``seg_l0_ft`` (ft) and the
    constants of Eqs. 15 and 21, A (lbf/ft^2), B (lbf/ft) and c (lbf s/ft); ``seg_line`` names
    the line of each segment. ``node_mass_slug``: (n_nodes,) slug. Attach points are on body
    ``attach_body`` at body-frame [x, z] ft from the CPSS origin. ``probes``: load name ->
    (segment index, divisor of the segment tension).
    """

    node_names: tuple[str, ...]
    node_mass_slug: np.ndarray
    drag_node: int  # index of the chute node (drag at its Cp)
    attach_names: tuple[str, ...]
    attach_body: np.ndarray  # (nA,) body index of each attach point
    attach_point_ft: np.ndarray  # (nA, 2) body-frame [x, z] ft from the CPSS origin
    incidence: np.ndarray  # (S, M): +1 at segment end b, -1 at end a (M = nodes + attach points)
    seg_l0_ft: np.ndarray
    seg_a_lbf_per_ft2: np.ndarray
    seg_b_lbf_per_ft: np.ndarray
    seg_c_lbf_s_per_ft: np.ndarray
    seg_line: tuple[str, ...]
    damping: np.ndarray  # (nodes, M): lumped-mass viscous damping, F = -damping @ V_aug
    probes: dict = field(default_factory=dict)  # name -> (segment index, load divisor)

    @property
    def n_nodes(self) -> int:
        """Number of free point-mass nodes.

        Returns:
            ``len(node_names)``, an int.
        """
        return len(self.node_names)

    @property
    def n_segments(self) -> int:
        """Number of line segments (rows of ``incidence``).

        Returns:
            S, an int.
        """
        return self.incidence.shape[0]

    def node(self, name: str) -> int:
        """Index of the node ``name`` (ValueError where it is not a node).

        Arguments:
            name: a node name (e.g. "chute", "epjd", "ext1").

        Returns:
            Its index in ``node_names`` (a row of the node arrays), an int.

        Raises:
            ValueError: ``name`` is not a node (an attach point is not one).
        """
        return self.node_names.index(name)

    def segments_of(self, line: str) -> list[int]:
        """Indices of the segments of ``line`` ("ext", "kev" or "sling"), start to end.

        Arguments:
            line: the line name.

        Returns:
            The segment indices (rows of ``incidence``), in order from the line's start;
            empty where the network has no such line.
        """
        return [i for i, n in enumerate(self.seg_line) if n == line]

    def __hash__(self):
        return id(self)

    def __eq__(self, other):
        return self is other


class _Builder:
    def __init__(self, lumped: bool):
        self.lumped = lumped
        self.nodes: list[tuple[str, float]] = []
        self.attach: list[tuple[str, int, np.ndarray]] = []
        self.segs: list[tuple[str, str, float, float, float, float, str]] = []
        self.damp: list[tuple[str, str, str, float]] = []
        self.probes: dict[str, tuple[str, float]] = {}

    def add_node(self, name, mass_slug):
        self.nodes.append((name, float(mass_slug)))
        return name

    def add_attach(self, name, body, point_ft):
        self.attach.append((name, int(body), np.asarray(point_ft, dtype=float)))
        return name

    def chain(
        self,
        line_name: str,
        spec: LineSpec,
        start: str,
        end: str,
        extra_l0_first_ft=0.0,
        zeta_pm=0.3,
    ):
        """start -> [N lumped masses] -> end; returns the names of the segments' nodes in order."""
        n = spec.n_lumped if self.lumped else 0
        k = n + 1
        a_s = k * k * spec.a_lbf_per_ft2 * spec.n_parallel
        b_s = k * spec.b_lbf_per_ft * spec.n_parallel
        c_s = k * spec.c_lbf_s_per_ft * spec.n_parallel
        l0 = spec.length_ft / k
        m_i = spec.mass_lbm * spec.n_parallel / max(n, 1) / LBM_PER_SLUG
        names = [start] + [self.add_node(f"{line_name}{i + 1}", m_i) for i in range(n)] + [end]
        for i in range(k):
            extra = extra_l0_first_ft if i == 0 else 0.0
            self.segs.append((names[i], names[i + 1], l0 + extra, a_s, b_s, c_s, line_name))
        c_pm = 2.0 * zeta_pm * np.sqrt(b_s * m_i)
        for i in range(1, k):
            self.damp.append((names[i], names[i - 1], names[i + 1], c_pm))
        return names

    def build(self) -> Network:
        node_names = tuple(n for n, _ in self.nodes)
        attach_names = tuple(a for a, _, _ in self.attach)
        all_names = node_names + attach_names
        idx = {n: i for i, n in enumerate(all_names)}
        s, m = len(self.segs), len(all_names)
        inc = np.zeros((s, m))
        for i, (a, b, *_rest) in enumerate(self.segs):
            inc[i, idx[a]] -= 1.0
            inc[i, idx[b]] += 1.0
        damp = np.zeros((len(node_names), m))
        for node, prev, nxt, c_pm in self.damp:
            damp[idx[node], idx[node]] += c_pm
            damp[idx[node], idx[prev]] -= 0.5 * c_pm
            damp[idx[node], idx[nxt]] -= 0.5 * c_pm
        seg_names = [(a, b) for a, b, *_ in self.segs]
        probes = {}
        for pname, (end_name, divisor) in self.probes.items():
            hits = [i for i, (a, b) in enumerate(seg_names) if end_name in (a, b)]
            probes[pname] = (hits[-1], divisor)
        return Network(
            node_names=node_names,
            node_mass_slug=np.array([mm for _, mm in self.nodes]),
            drag_node=node_names.index("chute"),
            attach_names=attach_names,
            attach_body=np.array([b for _, b, _ in self.attach], dtype=int),
            attach_point_ft=np.array([p for _, _, p in self.attach]).reshape(-1, 2),
            incidence=inc,
            seg_l0_ft=np.array([x[2] for x in self.segs]),
            seg_a_lbf_per_ft2=np.array([x[3] for x in self.segs]),
            seg_b_lbf_per_ft=np.array([x[4] for x in self.segs]),
            seg_c_lbf_s_per_ft=np.array([x[5] for x in self.segs]),
            seg_line=tuple(x[6] for x in self.segs),
            damping=damp,
            probes=probes,
        )


def build_network(system: System, stage: str, line_model: str, body: int = 0) -> Network:
    """Network of one stage.

    stage: ``"carried"`` (extraction line ends at the EFTC: standard flights, and backstop flights
    before ramp clear), ``"stowed"`` (backstop after ramp clear, confluence fixed on the shelf),
    ``"released"`` (backstop, confluence free). ``body`` is the body the attach points belong to.

    Arguments:
        system: the reference-file constants (line specs, masses, attach points).
        stage: "carried", "stowed" or "released" (above).
        line_model: "lumped" (each line with its ``n_lumped`` point masses) or "massless"
            (one segment per line, no interior nodes).
        body: index of the body that carries the attach points (default 0).

    Returns:
        The :class:`Network`, its ``probes`` naming the segments of the measured loads.

    Raises:
        ValueError: ``line_model`` is not one of :data:`LINE_MODELS`, or ``stage`` is unknown.
    """
    if line_model not in LINE_MODELS:
        raise ValueError(f"line model {line_model!r}: expected one of {LINE_MODELS}")
    b = _Builder(lumped=line_model == "lumped")
    b.add_node("chute", system.chute_mass_slug)
    cp = system.chute_cp_from_confluence_ft
    zeta = system.lumped_damping_ratio
    if stage == "carried":
        b.add_attach("eftc", body, system.eftc_ft)
        b.chain("ext", system.extraction_line, "chute", "eftc", cp, zeta)
        b.probes["extraction_line_lbf"] = ("eftc", 1.0)
    elif stage in ("stowed", "released"):
        epjd = b.add_node("epjd", system.epjd_mass_slug)
        b.chain("ext", system.extraction_line, "chute", epjd, cp, zeta)
        if stage == "stowed":
            conf = b.add_attach("confluence", body, system.confluence_stowed_ft)
        else:
            conf = b.add_node("confluence", system.confluence_mass_slug)
        b.add_attach("backstop", body, system.backstop_attach_ft)
        b.chain("kev", system.kevlar_line, epjd, conf, 0.0, zeta)
        b.chain("sling", system.sling_line, conf, "backstop", 0.0, zeta)
        b.probes["extraction_line_lbf"] = ("epjd", 1.0)
        b.probes["reposition_line_lbf"] = ("epjd", 1.0)
        b.probes["sling_lbf"] = ("backstop", 2.0)  # per sling (port = stbd in the plane)
    else:
        raise ValueError(f"unknown stage {stage!r}")
    net = b.build()
    if stage in ("stowed", "released"):
        # probes by line: the extraction segment ending at the EPJD, the Kevlar one starting there
        ext = net.segments_of("ext")[-1]
        kev = net.segments_of("kev")[0]
        sling = net.segments_of("sling")[-1]
        net.probes.update(
            {
                "extraction_line_lbf": (ext, 1.0),
                "reposition_line_lbf": (kev, 1.0),
                "sling_lbf": (sling, 2.0),
            }
        )
    return net
