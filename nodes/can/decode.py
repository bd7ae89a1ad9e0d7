"""Decode batches of frames with a DBC: matching, counting, J1939 transport, vectorised decoding.

:class:`Decoder` is stateful (J1939 BAM sessions, running counters) so that the live bridge can
feed it small batches and the offline CLI one batch per log with identical results. Frames are
matched to DBC messages as :class:`nodes.can.dbc.MessageIndex` says: the exact (identifier,
standard/extended) first, then, for J1939 parameter groups (see :func:`nodes.can.dbc.is_j1939`),
the PGN whatever the source address (a PGN shared by several messages by its source address
first), optionally filtered to one source address. Nothing here raises on bad frames: unknown
identifiers, short frames (fewer data bytes than the DBC message length), error and remote
frames are counted.
"""
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from nodes.can import frames as frames_mod
from nodes.can import j1939
from nodes.can.dbc import is_j1939, message_index
from nodes.can.vectorized import MessageDecoder


@dataclass
class DecodedMessage:
    """Decoded samples of one DBC message.

    Attributes:
        name: DBC message name.
        timestamp: float64[M], frame times [s].
        source_address: uint8[M] J1939 source addresses (None for non-J1939 messages).
        values: signal name -> float64[M] physical values (DBC units, NaN = absent/masked).
        masked: signal name -> number of J1939 error/not-available values masked.
    """

    name: str
    timestamp: np.ndarray
    source_address: np.ndarray
    values: dict
    masked: dict = field(default_factory=dict)

    def __len__(self):
        """Return the number of samples."""
        return int(self.timestamp.shape[0])


@dataclass
class DecodeCounts:
    """Running frame counters of a :class:`Decoder` (all integers)."""

    frames: int = 0
    decoded_frames: int = 0
    error_frames: int = 0
    remote_frames: int = 0
    short_frames: int = 0
    filtered_frames: int = 0
    transport_frames: int = 0
    transport_messages: int = 0
    transport_errors: int = 0
    masked_values: int = 0
    unknown_ids: Counter = field(default_factory=Counter)

    @property
    def unknown_frames(self):
        """Number of frames whose identifier the DBC does not define."""
        return int(sum(self.unknown_ids.values()))

    def as_dict(self):
        """Plain-JSON form; unknown IDs keyed by hex identifier, most frequent first."""
        out = {k: int(getattr(self, k)) for k in (
            'frames', 'decoded_frames', 'error_frames', 'remote_frames', 'short_frames',
            'filtered_frames', 'transport_frames', 'transport_messages', 'transport_errors',
            'masked_values')}
        out['unknown_frames'] = self.unknown_frames
        out['unknown_ids'] = dict(self.unknown_ids.most_common())
        return out


def format_id(arbitration_id, is_extended):
    """Hex identifier as candump prints it: 3 digits standard, 8 digits extended."""
    return f'0x{arbitration_id:08X}' if is_extended else f'0x{arbitration_id:03X}'


def merge_decoded(parts):
    """Concatenate DecodedMessage parts of one message, sorted by time (stable)."""
    if len(parts) == 1:
        return parts[0]
    t = np.concatenate([p.timestamp for p in parts])
    if np.any(t[1:] < t[:-1]):          # chunks of a log in time order need no sort
        order = np.argsort(t, kind='stable')
    else:
        order = slice(None)
    sa = None
    if parts[0].source_address is not None:
        sa = np.concatenate([p.source_address for p in parts])[order]
    values = {k: np.concatenate([p.values[k] for p in parts])[order] for k in parts[0].values}
    masked = Counter()
    for p in parts:
        masked.update(p.masked)
    return DecodedMessage(parts[0].name, t[order], sa, values, dict(masked))


def _payload_rows(data):
    """``idx -> data[idx]``; 8-byte rows are gathered as one 64-bit word each (6x faster)."""
    if data.ndim == 2 and data.shape[1] == 8 and data.dtype == np.uint8 \
            and data.flags['C_CONTIGUOUS']:
        words = data.view('<u8').reshape(-1)
        return lambda idx: words[idx].view(np.uint8).reshape(-1, 8)
    return data.__getitem__


class Decoder:
    """Stateful batch decoder for one DBC.

    Args:
        database: cantools database (see :func:`nodes.can.dbc.load_dbc`).
        source_address: keep only J1939 frames from this source address (None: all).
        j1939_mask: mask J1939 error/not-available values in J1939 messages (default True).
    """

    def __init__(self, database, source_address=None, j1939_mask=True):
        """Compile one vectorised decoder per DBC message and the ID lookup tables."""
        self.database = database
        self.source_address = source_address
        self.counts = DecodeCounts()
        self.bam = j1939.BamReassembler()
        self._entries = []                                   # group code -> (decoder, pg)
        self._std_lut = np.full(0x800, -1, dtype=np.int16)   # 11-bit id -> code
        self._pgn_lut = np.full(1 << 18, -1, dtype=np.int16)  # PGN -> code
        index = message_index(database)
        self.pgn_collisions = index.collisions
        codes = {}
        for message in database.messages:
            pg = is_j1939(message, database)
            codes[message.name] = len(self._entries)
            self._entries.append((MessageDecoder(message, na_mask=pg and j1939_mask), pg))
        ext = {}
        for (frame_id, extended), message in index.exact.items():
            code = codes[message.name]
            if extended:
                # a J1939 group alone on its PGN is found by the PGN table all the same
                if not self._entries[code][1] or j1939.message_pgn(frame_id) in index.collisions:
                    ext[frame_id] = code
            else:
                self._std_lut[frame_id] = code
        for pgn, message in index.by_pgn.items():
            self._pgn_lut[pgn] = codes[message.name]
        keys = sorted(index.by_pgn_source)
        self._pgn_sa_keys = np.array([(p << 8) | sa for p, sa in keys], dtype=np.int64)
        self._pgn_sa_codes = np.array([codes[index.by_pgn_source[k].name] for k in keys],
                                      dtype=np.int16)
        self.has_j1939 = any(pg for _, pg in self._entries)
        self._ext_ids = np.array(sorted(ext), dtype=np.int64)
        self._ext_codes = np.array([ext[i] for i in sorted(ext)], dtype=np.int16)
        self.unknown_code = len(self._entries)
        self.none_code = self.unknown_code + 1

    @staticmethod
    def _sorted_lookup(keys, codes, values, code, rows):
        """Set ``code[rows]`` where ``values[rows]`` is one of the sorted ``keys``."""
        if len(keys) == 0 or len(rows) == 0:
            return
        pos = np.minimum(np.searchsorted(keys, values[rows]), len(keys) - 1)
        hit = keys[pos] == values[rows]
        code[rows[hit]] = codes[pos[hit]]

    def _codes(self, frames):
        """Return (group code per frame, PGNs or None).

        A code indexes the DBC messages; :attr:`unknown_code` marks identifiers the DBC lacks
        and :attr:`none_code` frames without decodable data (error and remote frames).
        """
        ids = frames.arbitration_id
        ext = frames.is_extended
        code = np.full(len(ids), -1, dtype=np.int16)
        std = ~ext & (ids < 0x800)
        code[std] = self._std_lut[ids[std]]
        self._sorted_lookup(self._ext_ids, self._ext_codes, ids.astype(np.int64), code,
                            np.flatnonzero(ext))
        pgn = None
        if self.has_j1939:
            pgn = j1939.pgn_of(ids)
            rest = np.flatnonzero(ext & (code < 0))
            if len(self._pgn_sa_keys) and len(rest):
                key = (pgn.astype(np.int64) << 8) | (ids.astype(np.int64) & 0xFF)
                self._sorted_lookup(self._pgn_sa_keys, self._pgn_sa_codes, key, code, rest)
                rest = rest[code[rest] < 0]
            code[rest] = self._pgn_lut[pgn[rest]]
        code[code < 0] = self.unknown_code
        code[frames.is_error | frames.is_remote] = self.none_code
        return code, pgn

    def _transport(self, frames, code, pgn):
        """Feed J1939 TP frames to the reassembler; return reassembled frames."""
        tp = (code == self.unknown_code) & frames.is_extended & (
            (pgn == j1939.PGN_TP_CM) | (pgn == j1939.PGN_TP_DT))
        if not tp.any():
            return None, tp
        errors = self.bam.errors + self.bam.timeouts
        done = self.bam.feed(frames.timestamp[tp], frames.arbitration_id[tp], frames.dlc[tp],
                             frames.data[tp])
        self.counts.transport_frames += int(np.count_nonzero(tp))
        self.counts.transport_messages += len(done)
        self.counts.transport_errors += self.bam.errors + self.bam.timeouts - errors
        if not done:
            return None, tp
        t, ids, payloads = zip(*done)
        return frames_mod.from_columns(t, ids, np.ones(len(done), bool), payloads), tp

    def _groups(self, code):
        """Yield (group code, frame indices in time order) for every present group."""
        order = np.argsort(code.astype(np.uint16), kind='stable')   # radix sort, 16-bit
        bounds = np.r_[0, np.cumsum(np.bincount(code, minlength=self.none_code + 1))]
        for group in np.flatnonzero(bounds[1:] > bounds[:-1]).tolist():
            if group != self.none_code:
                yield group, order[bounds[group]:bounds[group + 1]]

    def _count_unknown(self, frames, idx):
        ids = frames.arbitration_id[idx].astype(np.int64) | (
            frames.is_extended[idx].astype(np.int64) << 32)
        uniq, n = np.unique(ids, return_counts=True)
        for key, count in zip(uniq.tolist(), n.tolist()):
            self.counts.unknown_ids[format_id(key & 0x1FFFFFFF, key >> 32)] += count

    def _decode_groups(self, frames, code, count_frames):
        """Decode each known group of frames; returns name -> DecodedMessage."""
        out = {}
        payload = _payload_rows(frames.data)
        for group, idx in self._groups(code):
            if group == self.unknown_code:
                if count_frames:
                    self._count_unknown(frames, idx)
                continue
            decoder, pg = self._entries[group]
            sa = None
            if pg:
                sa = j1939.source_address_of(frames.arbitration_id[idx])
                if self.source_address is not None:
                    keep = sa == self.source_address
                    self.counts.filtered_frames += int(np.count_nonzero(~keep))
                    idx, sa = idx[keep], sa[keep]
            long_enough = frames.dlc[idx] >= decoder.length
            if not long_enough.all():
                self.counts.short_frames += int(np.count_nonzero(~long_enough))
                idx = idx[long_enough]
                sa = None if sa is None else sa[long_enough]
            if len(idx) == 0:
                continue
            values, masked = decoder.decode(payload(idx))
            if count_frames:
                self.counts.decoded_frames += len(idx)
            self.counts.masked_values += sum(masked.values())
            out[decoder.name] = DecodedMessage(decoder.name, frames.timestamp[idx], sa,
                                               values, masked)
        return out

    def decode(self, frames):
        """Decode one batch of frames (any order; sorted by time here).

        Returns:
            dict message name -> :class:`DecodedMessage` for messages present in the batch.
        """
        frames = frames_mod.sort_by_time(frames)
        self.counts.frames += len(frames)
        self.counts.error_frames += int(np.count_nonzero(frames.is_error))
        self.counts.remote_frames += int(np.count_nonzero(frames.is_remote & ~frames.is_error))
        if len(frames) == 0:
            return {}
        code, pgn = self._codes(frames)
        reassembled = None
        if self.has_j1939:
            reassembled, tp = self._transport(frames, code, pgn)
            code[tp] = self.none_code
        out = self._decode_groups(frames, code, count_frames=True)
        if reassembled is not None:
            extra = self._decode_groups(reassembled, self._codes(reassembled)[0],
                                        count_frames=False)
            for name, part in extra.items():
                out[name] = merge_decoded([out[name], part]) if name in out else part
        return out
