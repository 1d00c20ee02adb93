"""Pure batch codec of the itire sensor-node frames (shared by the DAQ and the simulator's node).

The layouts come from ``daq/itire.dbc`` (loaded once with cantools): byte offsets and types
of every signal are derived from the DBC at start-up and turned into numpy structured
dtypes, so encode and decode are a few vectorised numpy operations per batch, with no
per-frame Python (cantools' per-frame ``decode_message`` is ~200k frames/s; this path is
several M frames/s, see ``bench/bench_daq_decode.py``).

Channel order: the node's 9 channels are, in this order, the strain signals
``ITIRE_STRAIN_R1.CIRC, .DIAG, .LAT, ITIRE_STRAIN_R2.CIRC, ..., ITIRE_STRAIN_R3.LAT``
(:attr:`Contract.strain_signals`); ``counts`` arrays are ``(N, 9)`` in that order.
CAN IDs: ``template_id + node_stride * node`` (DBC attributes ``NodeIdStride``, ``MaxNodes``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from itire.errors import ConfigError

DBC_PATH = Path(__file__).with_name("itire.dbc")
STRAIN_MESSAGES = ("ITIRE_STRAIN_R1", "ITIRE_STRAIN_R2", "ITIRE_STRAIN_R3")
GRID_SIGNALS = ("CIRC", "DIAG", "LAT")
ANGLE_MESSAGE = "ITIRE_ANGLE"
STATUS_MESSAGE = "ITIRE_STATUS"
FD_MESSAGE = "ITIRE_STRAIN_FD"
FD_INSTANTS = 3
ANGLE_LSB_RAD = 2.0 * math.pi / 65536.0

# kind codes of an ID's offset within a node's block
KIND_UNKNOWN = -1
KIND_ANGLE = 3
KIND_STATUS = 4
KIND_FD = 8
# frame groups of :meth:`Contract.group_classical` (code = group * max_nodes + node)
GROUP_STRAIN, GROUP_ANGLE, GROUP_STATUS, GROUP_FD = 0, 1, 2, 3
GROUPS = 4
#: payload lengths of :meth:`Contract.group_classical`'s table (0..64 bytes: CAN FD's largest)
LENGTHS = 65


def _dtype_of(message) -> np.dtype:
    """A numpy structured dtype of a DBC message (byte-aligned little-endian 8/16-bit signals only)."""
    names, formats, offsets = [], [], []
    for s in message.signals:
        if s.byte_order != "little_endian" or s.start % 8 or s.length not in (8, 16):
            raise ConfigError(
                f"{DBC_PATH.name}: {message.name}.{s.name}: the batch codec needs byte-aligned "
                f"little-endian 8/16-bit signals (start {s.start}, length {s.length}, {s.byte_order})"
            )
        names.append(s.name)
        formats.append(("<i" if s.is_signed else "<u") + str(s.length // 8))
        offsets.append(s.start // 8)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": message.length})


@dataclass(frozen=True, slots=True)
class Decoded:
    """One decoded batch, flat arrays over frames of all nodes (``node`` column).

    Strain rows are per rosette sample (an FD frame expands into 3 instants x 3 rosettes):
    ``s_node, s_rosette (0..2), s_counter (uint16), s_counts (n, 3) int16, s_index`` (row of
    the input batch, for its timestamp). Angle rows: ``a_node, a_counter, a_angle_rad,
    a_index_count, a_omega (rad/s, NaN from FD frames), a_index``. Status rows: ``st_node,
    st_state, st_sat_flags, st_excitation_v, st_temperature_c, st_heartbeat, st_index``.
    ``unknown``/``malformed``: boolean masks over the input rows (ID not in the contract /
    known ID with a wrong DLC).
    """

    s_node: np.ndarray
    s_rosette: np.ndarray
    s_counter: np.ndarray
    s_counts: np.ndarray
    s_index: np.ndarray
    a_node: np.ndarray
    a_counter: np.ndarray
    a_angle_rad: np.ndarray
    a_index_count: np.ndarray
    a_omega: np.ndarray
    a_index: np.ndarray
    st_node: np.ndarray
    st_state: np.ndarray
    st_sat_flags: np.ndarray
    st_excitation_v: np.ndarray
    st_temperature_c: np.ndarray
    st_heartbeat: np.ndarray
    st_index: np.ndarray
    unknown: np.ndarray
    malformed: np.ndarray

    def for_node(self, node: int) -> dict[str, np.ndarray]:
        """One node's rows: ``{"rosette", "counter", "counts", "index", "angle_counter", ...}``."""
        s, a, st = self.s_node == node, self.a_node == node, self.st_node == node
        return {
            "rosette": self.s_rosette[s], "counter": self.s_counter[s], "counts": self.s_counts[s],
            "index": self.s_index[s], "angle_counter": self.a_counter[a], "angle_rad": self.a_angle_rad[a],
            "index_count": self.a_index_count[a], "omega": self.a_omega[a], "angle_index": self.a_index[a],
            "state": self.st_state[st], "sat_flags": self.st_sat_flags[st],
            "heartbeat": self.st_heartbeat[st], "excitation_v": self.st_excitation_v[st],
            "status_index": self.st_index[st],
        }  # fmt: skip


class Contract:
    """The frame layouts of the DBC as numpy dtypes, plus batch encode/decode.

    Parameters
    ----------
    dbc_path : the DBC file (default ``daq/itire.dbc``).
    """

    def __init__(self, dbc_path: str | Path = DBC_PATH) -> None:
        import cantools  # only at start-up

        self.dbc_path = Path(dbc_path)
        try:
            self.db = cantools.database.load_file(str(self.dbc_path))
        except Exception as exc:  # cantools raises several unrelated types
            raise ConfigError(f"{self.dbc_path}: cannot load the DBC: {exc}") from exc
        attrs = self.db.dbc.attributes if self.db.dbc is not None else {}
        self.node_stride = int(attrs["NodeIdStride"].value) if "NodeIdStride" in attrs else 16
        self.max_nodes = int(attrs["MaxNodes"].value) if "MaxNodes" in attrs else 16
        msg = self.db.get_message_by_name
        self.strain_msgs = tuple(msg(n) for n in STRAIN_MESSAGES)
        self.angle_msg, self.status_msg, self.fd_msg = (
            msg(ANGLE_MESSAGE),
            msg(STATUS_MESSAGE),
            msg(FD_MESSAGE),
        )
        self.base_id = min(m.frame_id for m in self.db.messages)
        self.strain_dtype = _dtype_of(self.strain_msgs[0])
        for m in self.strain_msgs[1:]:
            if _dtype_of(m) != self.strain_dtype:
                raise ConfigError(f"{self.dbc_path.name}: {m.name} differs from {self.strain_msgs[0].name}")
        f = self.strain_dtype.fields
        #: CIRC, DIAG, LAT int16 at bytes 2, 4, 6 (the DBC's layout): the counts are a view of the rows
        self._grids_in_row = self.strain_dtype.itemsize % 2 == 0 and all(
            f[g][0] == np.dtype("<i2") and f[g][1] == 2 + 2 * j for j, g in enumerate(GRID_SIGNALS)
        )
        self.angle_dtype = _dtype_of(self.angle_msg)
        self.status_dtype = _dtype_of(self.status_msg)
        self.fd_dtype = _dtype_of(self.fd_msg)
        self.strain_signals = tuple(f"{m.name}.{g}" for m in self.strain_msgs for g in GRID_SIGNALS)
        self.fd_fields = tuple(
            f"S{s}_R{k + 1}_{g}" for s in range(FD_INSTANTS) for k in range(3) for g in GRID_SIGNALS
        )
        # offset within a node's ID block -> kind (0..2 rosette, 3 angle, 4 status, 8 FD)
        self.kind_table = np.full(self.node_stride, KIND_UNKNOWN, dtype=np.int8)
        self.length_table = np.zeros(self.node_stride, dtype=np.int16)
        kinds = [(k, m) for k, m in enumerate(self.strain_msgs)]
        kinds += [(KIND_ANGLE, self.angle_msg), (KIND_STATUS, self.status_msg), (KIND_FD, self.fd_msg)]
        for kind, m in kinds:
            off = m.frame_id - self.base_id
            if not 0 <= off < self.node_stride:
                raise ConfigError(
                    f"{self.dbc_path.name}: {m.name} ID 0x{m.frame_id:X} outside the node block"
                )
            self.kind_table[off] = kind
            self.length_table[off] = m.length
        self._group_tables()
        self.angle_scale = self.angle_msg.get_signal_by_name("ANGLE").scale
        self.omega_scale = self.angle_msg.get_signal_by_name("OMEGA").scale
        self.excitation_scale = self.status_msg.get_signal_by_name("EXCITATION").scale

    def _group_tables(self) -> None:
        """Per-ID tables of :meth:`group_classical`, fixed per contract: the group code, the
        rosette (0..2, strain IDs) and the payload length of every ID in the nodes' range."""
        mx = self.max_nodes
        hi = self.base_id + self.node_stride * mx
        self.group_unknown, self.group_malformed = GROUPS * mx, GROUPS * mx + 1
        self.group_codes = GROUPS * mx + 2
        dtype = np.uint8 if self.group_codes <= 256 else np.uint16
        code_by_id = np.full(hi + 1, self.group_unknown, dtype)
        self._rosette_by_id = np.zeros(hi + 1, np.int64)
        length_by_id = np.full(hi + 1, -1, np.int64)
        group_of = {0: GROUP_STRAIN, 1: GROUP_STRAIN, 2: GROUP_STRAIN, KIND_ANGLE: GROUP_ANGLE,
                    KIND_STATUS: GROUP_STATUS, KIND_FD: GROUP_FD}  # fmt: skip
        for off, kind in enumerate(self.kind_table.tolist()):
            if kind == KIND_UNKNOWN:
                continue
            ids = self.base_id + off + self.node_stride * np.arange(mx)
            code_by_id[ids] = group_of[kind] * mx + np.arange(mx)
            self._rosette_by_id[ids] = kind if kind <= 2 else 0
            length_by_id[ids] = self.length_table[off]
        # the group code by ID and payload length in one table (a known ID with another length:
        # malformed): one lookup a frame at ``id * LENGTHS + length``
        by_len = np.repeat(code_by_id[:, None], LENGTHS, axis=1)
        known = code_by_id != self.group_unknown
        wrong = known[:, None] & (np.arange(LENGTHS)[None, :] != length_by_id[:, None])
        by_len[wrong] = self.group_malformed
        self._code_by_id_length = by_len.reshape(-1)
        #: every classical layout is one 8-byte word (the DBC's): :meth:`group_classical` applies
        self._words8 = all(d.itemsize == 8 for d in (self.strain_dtype, self.angle_dtype, self.status_dtype))

    # ------------------------------------------------------------------ ids
    def node_ids(self, node: int) -> dict[str, int]:
        """CAN IDs of one node: ``{"r1", "r2", "r3", "angle", "status", "fd"}``."""
        self._check_node(node)
        off = self.node_stride * node
        ids = {f"r{k + 1}": m.frame_id + off for k, m in enumerate(self.strain_msgs)}
        ids.update(angle=self.angle_msg.frame_id + off, status=self.status_msg.frame_id + off)
        ids["fd"] = self.fd_msg.frame_id + off
        return ids

    def _check_node(self, node: int) -> None:
        if not (isinstance(node, int | np.integer) and 0 <= node < self.max_nodes):
            raise ConfigError(f"node id must be an integer in 0..{self.max_nodes - 1}, got {node!r}")

    def template_id(self, can_id: int) -> int:
        """The DBC's (node 0) ID of a node's frame ID (for cantools' own decoder)."""
        return self.base_id + (can_id - self.base_id) % self.node_stride

    def signal_exists(self, key: str) -> bool:
        """``"MESSAGE.SIGNAL"`` names a signal of the DBC."""
        name, _, sig = key.partition(".")
        try:
            m = self.db.get_message_by_name(name)
        except KeyError:
            return False
        return any(s.name == sig for s in m.signals)

    # ------------------------------------------------------------------ encode
    def encode_strain(self, counts: np.ndarray, counter0: int, node: int) -> tuple[np.ndarray, np.ndarray]:
        """Classical strain frames of ``N`` sample instants.

        Parameters
        ----------
        counts : (N, 9) integer ADC counts (clipped to int16).
        counter0 : sample counter of row 0 (taken modulo 65536; rows count up and wrap).
        node : node id.

        Returns
        -------
        ids : (3N,) int64 CAN IDs, order r1, r2, r3 per instant.
        data : (3N, 8) uint8 payloads.
        """
        self._check_node(node)
        c = np.asarray(counts)
        if c.ndim != 2 or c.shape[1] != 9:
            raise ValueError(f"counts must be (N, 9), got {c.shape}")
        n = c.shape[0]
        c16 = np.clip(c, -32768, 32767).astype(np.int16)
        rec = np.zeros((n, 3), dtype=self.strain_dtype)
        ctr = ((int(counter0) + np.arange(n, dtype=np.int64)) & 0xFFFF).astype(np.uint16)
        rec["COUNTER"] = ctr[:, None]
        for g, name in enumerate(GRID_SIGNALS):
            rec[name] = c16[:, g::3]
        ids = np.tile(np.array([m.frame_id for m in self.strain_msgs], dtype=np.int64), n)
        ids += self.node_stride * node
        return ids, rec.reshape(-1).view(np.uint8).reshape(3 * n, self.strain_dtype.itemsize)

    def encode_fd(
        self,
        counts: np.ndarray,
        counter0: int,
        node: int,
        angle_rad: np.ndarray | None = None,
        index_count: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """CAN FD strain frames: ``N // 3`` frames of 3 instants (a trailing partial triple is not sent).

        ``angle_rad``/``index_count`` (N,) are the reference angle and revolution count per
        instant; the frame carries those of its first instant. Returns ids (M,), data (M, 64).
        """
        self._check_node(node)
        c = np.clip(np.asarray(counts), -32768, 32767).astype(np.int16)
        m = c.shape[0] // FD_INSTANTS
        rec = np.zeros(m, dtype=self.fd_dtype)
        first = np.arange(m) * FD_INSTANTS
        rec["COUNTER"] = ((int(counter0) + first) & 0xFFFF).astype(np.uint16)
        if angle_rad is not None:
            rec["ANGLE"] = angle_to_raw(np.asarray(angle_rad)[first])
        if index_count is not None:
            rec["INDEX_COUNT"] = (np.asarray(index_count)[first].astype(np.int64) & 0xFFFF).astype(np.uint16)
        flat = c[: m * FD_INSTANTS].reshape(m, FD_INSTANTS * 9)
        for j, name in enumerate(self.fd_fields):
            rec[name] = flat[:, j]
        ids = np.full(m, self.fd_msg.frame_id + self.node_stride * node, dtype=np.int64)
        return ids, rec.view(np.uint8).reshape(m, self.fd_dtype.itemsize)

    def encode_angle(
        self,
        counters: np.ndarray,
        angle_rad: np.ndarray,
        index_count: np.ndarray,
        omega: np.ndarray,
        node: int,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Angle frames (one per element). ``angle_rad`` wrapped to [-pi, pi); omega in rad/s."""
        self._check_node(node)
        counters = np.atleast_1d(np.asarray(counters, dtype=np.int64))
        rec = np.zeros(counters.shape[0], dtype=self.angle_dtype)
        rec["COUNTER"] = (counters & 0xFFFF).astype(np.uint16)
        rec["ANGLE"] = angle_to_raw(np.asarray(angle_rad))
        rec["INDEX_COUNT"] = (np.asarray(index_count, dtype=np.int64) & 0xFFFF).astype(np.uint16)
        rec["OMEGA"] = np.clip(np.rint(np.asarray(omega, dtype=float) / self.omega_scale), -32768, 32767)
        ids = np.full(rec.shape[0], self.angle_msg.frame_id + self.node_stride * node, dtype=np.int64)
        return ids, rec.view(np.uint8).reshape(-1, self.angle_dtype.itemsize)

    def encode_status(
        self,
        node: int,
        heartbeat: np.ndarray,
        state: int = 1,
        sat_flags: np.ndarray | int = 0,
        excitation_v: float = 2.5,
        temperature_c: float = 25.0,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Status frames, one per ``heartbeat`` element."""
        self._check_node(node)
        hb = np.atleast_1d(np.asarray(heartbeat, dtype=np.int64))
        rec = np.zeros(hb.shape[0], dtype=self.status_dtype)
        rec["NODE_STATE"] = state
        rec["SAT_FLAGS"] = np.asarray(sat_flags, dtype=np.int64) & 0xFFFF
        rec["EXCITATION"] = int(round(excitation_v / self.excitation_scale))
        rec["TEMPERATURE"] = int(np.clip(round(temperature_c), -128, 127))
        rec["HEARTBEAT"] = (hb & 0xFFFF).astype(np.uint16)
        ids = np.full(hb.shape[0], self.status_msg.frame_id + self.node_stride * node, dtype=np.int64)
        return ids, rec.view(np.uint8).reshape(-1, self.status_dtype.itemsize)

    # ------------------------------------------------------------------ decode
    def group_classical(self, ids: np.ndarray, data: np.ndarray, lengths: np.ndarray) -> Grouped | None:
        """Group a batch of classical frames (``data`` (M, 8)) by kind and node: one table lookup per
        frame for its group code, the payload length included (a known ID at another length is
        malformed; the table fixed per contract), one stable sort of
        the codes (a radix sort: they are small integers), one gather of the payloads as 8-byte
        words. None for a wider batch (CAN FD frames: :meth:`decode_batch`).

        Unknown IDs and malformed frames are only grouped (codes ``group_unknown``,
        ``group_malformed``), never raised; an FD frame in a classical batch is malformed (its
        64-byte payload cannot be there), as in :meth:`decode_batch`.
        """
        if data.ndim != 2 or data.shape[1] != 8 or not self._words8:
            return None
        # one lookup by ID and length (IDs above the nodes' range: the last entry, an unknown ID)
        code = self._code_by_id_length.take(ids * LENGTHS + lengths, mode="clip")
        order = code.argsort(kind="stable")
        count = np.bincount(code, minlength=self.group_codes)
        words = np.ascontiguousarray(data).view("<u8").reshape(-1)[order]
        return Grouped(order, count, words)

    def rosettes_of(self, ids: np.ndarray) -> np.ndarray:
        """(n,) int64 rosette 0..2 of strain frame IDs (table lookup; 0 for other IDs)."""
        return self._rosette_by_id.take(ids, mode="clip")

    def strain_rows(self, words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Classical strain payloads as 8-byte words (n,) -> ``(counter (n,) uint16, counts (n, 3)
        int16)`` (views when the DBC's layout allows)."""
        srec = words.view(self.strain_dtype)
        if self._grids_in_row:
            return srec["COUNTER"], words.view(np.int16).reshape(-1, 4)[:, 1:4]
        return srec["COUNTER"], np.stack([srec[g] for g in GRID_SIGNALS], axis=1)

    def decode_batch(self, ids: np.ndarray, data: np.ndarray, dlc: np.ndarray) -> Decoded:
        """Decode a batch of frames of any nodes.

        Parameters
        ----------
        ids : (M,) integer arbitration IDs.
        data : (M, W) uint8 payloads, W >= 8 (64 when FD frames are present), zero padded.
        dlc : (M,) payload lengths in bytes.

        Never raises on frame content: unknown IDs and wrong lengths are only flagged.
        """
        ids = np.asarray(ids, dtype=np.int64)
        dlc = np.asarray(dlc, dtype=np.int64)
        data = np.ascontiguousarray(data, dtype=np.uint8)
        m = ids.shape[0]
        if data.ndim != 2 or data.shape[0] != m or dlc.shape[0] != m:
            raise ValueError(f"ids {ids.shape}, data {data.shape}, dlc {dlc.shape} disagree")
        rel = ids - self.base_id
        in_range = (rel >= 0) & (rel < self.node_stride * self.max_nodes)
        rel_c = np.where(in_range, rel, 0)
        node = rel_c // self.node_stride
        off = rel_c % self.node_stride
        kind = np.where(in_range, self.kind_table[off], KIND_UNKNOWN)
        known = kind != KIND_UNKNOWN
        need = self.length_table[off]
        malformed = known & ((dlc != need) | (need > data.shape[1]))
        ok = known & ~malformed
        width = data.shape[1]
        # frames of each kind (kind -1..15 -> 0..16) that decode: absent kinds cost nothing below
        present = np.bincount(kind[ok].astype(np.intp) + 1, minlength=self.node_stride + 1)
        words = data.view("<u8").reshape(-1) if width == 8 else None  # a classical frame as one word

        def rows(mask, dtype: np.dtype, kinds: tuple) -> tuple[np.ndarray, np.ndarray]:
            if not any(present[k + 1] for k in kinds):
                return np.zeros(0, np.intp), np.zeros(0, dtype=dtype)
            idx = np.flatnonzero(mask() if callable(mask) else mask)
            if words is not None and dtype.itemsize == 8:
                block = words[idx]  # one 8-byte gather per frame
            elif width != dtype.itemsize:
                block = np.ascontiguousarray(data[idx, : dtype.itemsize])
            else:
                block = data[idx]
            return idx, block.view(dtype).reshape(-1)

        # classical strain
        s_idx, srec = rows(lambda: ok & (kind.view(np.uint8) <= 2), self.strain_dtype, (0, 1, 2))  # -1 is 255
        if not s_idx.size:
            s_counts = np.zeros((0, 3), np.int16)
        elif self._grids_in_row:  # the three grids side by side: a view, no copy
            s_counts = srec.view(np.int16).reshape(-1, self.strain_dtype.itemsize // 2)[:, 1:4]
        else:
            s_counts = np.stack([srec[g] for g in GRID_SIGNALS], axis=1)
        s_node, s_ros, s_ctr = node[s_idx], kind[s_idx].astype(np.int64), srec["COUNTER"]
        # FD strain: expand into 3 instants x 3 rosettes
        f_idx, frec = rows(lambda: ok & (kind == KIND_FD), self.fd_dtype, (KIND_FD,))
        a_idx, arec = rows(lambda: ok & (kind == KIND_ANGLE), self.angle_dtype, (KIND_ANGLE,))
        a_node, a_ctr = node[a_idx], arec["COUNTER"]
        a_ang = arec["ANGLE"].astype(np.float64) * self.angle_scale
        a_ic, a_om = arec["INDEX_COUNT"], arec["OMEGA"].astype(np.float64) * self.omega_scale
        if f_idx.size:
            nf = f_idx.size
            vals = np.stack([frec[name] for name in self.fd_fields], axis=1).reshape(nf, FD_INSTANTS, 3, 3)
            inst = np.arange(FD_INSTANTS)
            fd_ctr = (frec["COUNTER"].astype(np.int64)[:, None, None] + inst[None, :, None]) & 0xFFFF
            fd_ctr = np.broadcast_to(fd_ctr, (nf, FD_INSTANTS, 3)).reshape(-1).astype(np.uint16)
            fd_ros = np.broadcast_to(np.arange(3)[None, None, :], (nf, FD_INSTANTS, 3)).reshape(-1)
            fd_rows = np.repeat(f_idx, FD_INSTANTS * 3)
            s_counts = np.concatenate([s_counts, vals.reshape(-1, 3)])
            s_node = np.concatenate([s_node, node[fd_rows]])
            s_ros = np.concatenate([s_ros, fd_ros])
            s_ctr = np.concatenate([s_ctr, fd_ctr])
            s_idx = np.concatenate([s_idx, fd_rows])
            a_idx = np.concatenate([a_idx, f_idx])
            a_node = np.concatenate([a_node, node[f_idx]])
            a_ctr = np.concatenate([a_ctr, frec["COUNTER"]])
            a_ang = np.concatenate([a_ang, frec["ANGLE"].astype(np.float64) * self.angle_scale])
            a_ic = np.concatenate([a_ic, frec["INDEX_COUNT"]])
            a_om = np.concatenate([a_om, np.full(nf, np.nan)])
        st_idx, strec = rows(lambda: ok & (kind == KIND_STATUS), self.status_dtype, (KIND_STATUS,))
        return Decoded(
            s_node=s_node,
            s_rosette=s_ros,
            s_counter=s_ctr,
            s_counts=s_counts,
            s_index=s_idx,
            a_node=a_node,
            a_counter=a_ctr,
            a_angle_rad=a_ang,
            a_index_count=a_ic,
            a_omega=a_om,
            a_index=a_idx,
            st_node=node[st_idx],
            st_state=strec["NODE_STATE"],
            st_sat_flags=strec["SAT_FLAGS"],
            st_excitation_v=strec["EXCITATION"].astype(np.float64) * self.excitation_scale,
            st_temperature_c=strec["TEMPERATURE"].astype(np.float64),
            st_heartbeat=strec["HEARTBEAT"],
            st_index=st_idx,
            unknown=~known,
            malformed=malformed,
        )


@dataclass(frozen=True, slots=True)
class Grouped:
    """One batch of classical frames grouped by kind and node (:meth:`Contract.group_classical`).

    ``order`` (M,) the input rows sorted by group code (stable: arrival order within a code);
    ``count`` (codes,) frames per code: ``group * max_nodes + node`` for the groups strain (the
    three rosettes together), angle, status, FD, then unknown IDs and malformed frames (known ID,
    wrong length); ``words`` (M,) the payloads in that order, one little-endian 8-byte word each.
    """

    order: np.ndarray
    count: np.ndarray
    words: np.ndarray


def angle_to_raw(angle_rad: np.ndarray) -> np.ndarray:
    """Angle (rad, any range) -> int16 raw, 2 pi/65536 per LSB, wrapped to [-pi, pi)."""
    raw = np.rint(np.asarray(angle_rad, dtype=float) / ANGLE_LSB_RAD).astype(np.int64)
    return ((raw + 32768) % 65536 - 32768).astype(np.int16)


_EIGHTS = np.zeros(0, np.int64)


def _eights(n: int) -> np.ndarray:
    """(n,) int64 of 8, read-only: a view of one array kept for the purpose (no new array a batch)."""
    global _EIGHTS
    if _EIGHTS.shape[0] < n:
        _EIGHTS = np.full(max(n, 2 * _EIGHTS.shape[0], 4096), 8, np.int64)
        _EIGHTS.flags.writeable = False
    return _EIGHTS[:n]


def pack_payloads(payloads: list[bytes], width: int | None = 8) -> tuple[np.ndarray, np.ndarray]:
    """List of payload bytes -> ((M, width) uint8 zero padded / truncated, (M,) lengths).

    ``width=None``: 8, or 64 when any payload is longer than 8 bytes (CAN FD). Fast path when
    every payload is exactly ``width`` bytes (one join + frombuffer).
    """
    n = len(payloads)
    if n and width in (None, 8):  # the common case, every payload 8 bytes: one join, one max()
        joined = b"".join(payloads)
        if len(joined) == 8 * n and max(map(len, payloads)) == 8:
            return np.frombuffer(joined, dtype=np.uint8).reshape(n, 8), _eights(n)
    lengths = np.fromiter(map(len, payloads), dtype=np.int64, count=n)
    if width is None:
        width = 64 if lengths.size and lengths.max() > 8 else 8
    if lengths.size and (lengths == width).all():
        return np.frombuffer(b"".join(payloads), dtype=np.uint8).reshape(-1, width), lengths
    buf = b"".join(p[:width].ljust(width, b"\0") for p in payloads)
    return np.frombuffer(buf, dtype=np.uint8).reshape(-1, width), lengths


@functools.cache
def default_contract() -> Contract:
    """The contract of the packaged ``daq/itire.dbc`` (loaded once)."""
    return Contract()


def encode_strain_frames(counts: np.ndarray, counter0: int, node: int) -> list[tuple[int, bytes]]:
    """Convenience: classical strain frames as ``[(arbitration_id, payload), ...]``."""
    ids, data = default_contract().encode_strain(counts, counter0, node)
    return [(int(i), bytes(d)) for i, d in zip(ids, data, strict=True)]


def decode_batch(ids: np.ndarray, data: np.ndarray, dlc: np.ndarray) -> Decoded:
    """:meth:`Contract.decode_batch` of the default contract."""
    return default_contract().decode_batch(ids, data, dlc)
