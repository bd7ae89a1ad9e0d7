"""Recorded bicycle rides: FIT, TCX, GPX and CSV readers into one :class:`Ride` of arrays.

Readers return a :class:`Ride` of per-sample arrays (NaN where a field is missing):
- FIT (Garmin/ANT+ activity files) through ``fitdecode`` (a maintained pure-Python decoder,
  imported only when a FIT file is read): ``record`` messages with timestamp, position,
  (enhanced_)speed, distance, (enhanced_)altitude, power, cadence, heart rate.
- GPX 1.0/1.1 (standard library XML): ``trkpt`` lat/lon, ``ele``, ``time`` and the usual
  extensions, matched by local name (Garmin TrackPointExtension ``cad``/``hr``/``speed``;
  power as ``power``, ``PowerInWatts`` or ``watts``). Distance from the positions (haversine).
- CSV with a header: time (``t_s``/``time_s``/``time``/``timestamp`` s or ISO 8601), speed
  (``speed_mps`` or ``speed_kmh``), ``distance_m``, elevation (``elevation_m``/``altitude_m``/
  ``ele``), power (``power_w``/``power``/``watts``), cadence (``cadence_rpm``/``cadence`` rpm or
  ``cadence_radps``), ``lat``/``lon``.
"""
import csv
from dataclasses import dataclass, field
import datetime as _dt
import math
from pathlib import Path
import struct
import xml.etree.ElementTree as ET

import numpy as np


RPM = 2.0 * math.pi / 60.0
FIT_EPOCH = _dt.datetime(1989, 12, 31, tzinfo=_dt.timezone.utc)
EARTH_RADIUS_M = 6371008.8
MAX_SPEED_MPS = 25.0
ABSOLUTE_EPOCH_S = 1e8             # stamps above this are UNIX times (after 1973)
MAX_ACCEL_MPS2 = 5.0
MAX_POWER_W = 2500.0
MAX_CADENCE_RPM = 200.0
FIELDS = ('speed_mps', 'distance_m', 'elevation_m', 'power_w', 'cadence_radps',
          'heart_rate_bpm', 'lat_deg', 'lon_deg')


@dataclass
class Ride:
    """Per-sample arrays of a recorded ride (NaN where missing); t_s from the first sample."""

    t_s: np.ndarray
    speed_mps: np.ndarray
    distance_m: np.ndarray
    elevation_m: np.ndarray
    power_w: np.ndarray
    cadence_radps: np.ndarray
    heart_rate_bpm: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    source: str = ''
    start_time: object = None
    meta: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)

    def __len__(self):
        return len(self.t_s)

    @property
    def has_power(self):
        """Whether any sample carries a power-meter value."""
        return bool(np.isfinite(self.power_w).any())


def _ride_from_columns(cols, source, start_time=None, meta=None, warnings=None):
    n = len(cols['t_s'])
    arrays = {k: np.asarray(cols.get(k, np.full(n, np.nan)), dtype=float) for k in FIELDS}
    t = np.asarray(cols['t_s'], dtype=float)
    if n == 0:
        raise ValueError(f'{source}: no samples')
    fin = t[np.isfinite(t)]
    if start_time is None and len(fin) and fin[0] > ABSOLUTE_EPOCH_S:
        start_time = float(fin[0])          # absolute stamps: UNIX time of the first sample
    return Ride(t_s=t - t[np.isfinite(t)][0] if np.isfinite(t).any() else t, source=source,
                start_time=start_time, meta=dict(meta or {}), warnings=list(warnings or []),
                **arrays)


def _seconds(value):
    if value is None:
        return np.nan
    if isinstance(value, _dt.datetime):
        if value.tzinfo is None:
            value = value.replace(tzinfo=_dt.timezone.utc)
        return value.timestamp()
    return float(value)


# ----------------------------------------------------------------- FIT


FIT_META_MESSAGES = ('file_id', 'user_profile', 'sport', 'session', 'bike_profile',
                     'zones_target')


def _in_range(value, lo, hi):
    """``float(value)`` when it is a number in [lo, hi], else None (FIT 0 = not set)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool) and lo <= value <= hi:
        return float(value)
    return None


def _fit_meta(meta, name, fields):
    """Keep what the models use from the FIT header-like messages (first one wins).

    ``user_profile``: weight, gender, age, height, resting and maximal heart rate;
    ``zones_target``: functional threshold power, maximal and threshold heart rate;
    ``session``: its threshold power. Values outside physiological ranges (0 = not set on
    many devices) are not kept.
    """
    def put(key, value):
        if value is not None and key not in meta:
            meta[key] = value.name if hasattr(value, 'name') else value
    if name == 'file_id':
        put('manufacturer', fields.get('manufacturer'))
        put('product', fields.get('garmin_product') or fields.get('product_name')
            or fields.get('product'))
    elif name == 'user_profile':
        put('rider_weight_kg', _in_range(fields.get('weight'), 20.0, 250.0))
        put('gender', fields.get('gender'))
        put('age_years', _in_range(fields.get('age'), 5, 100))
        put('height_m', _in_range(fields.get('height'), 1.0, 2.5))
        put('resting_heart_rate_bpm', _in_range(fields.get('resting_heart_rate'), 25, 110))
        put('max_heart_rate_bpm', _in_range(
            fields.get('default_max_biking_heart_rate') or fields.get('default_max_heart_rate'),
            120, 230))
    elif name == 'zones_target':
        put('ftp_w', _in_range(fields.get('functional_threshold_power'), 50, 600))
        put('zones_max_heart_rate_bpm', _in_range(fields.get('max_heart_rate'), 120, 230))
        put('threshold_heart_rate_bpm', _in_range(fields.get('threshold_heart_rate'), 100, 220))
    elif name in ('sport', 'session'):
        put('sport', fields.get('sport'))
        put('sub_sport', fields.get('sub_sport'))
        if name == 'session':
            put('threshold_power_w', _in_range(fields.get('threshold_power'), 50, 600))
            put('session_distance_m', fields.get('total_distance'))
    elif name == 'bike_profile':
        put('bike_weight_kg', _in_range(fields.get('bike_weight'), 3.0, 60.0))
        put('bike_sport', fields.get('sub_sport') or fields.get('sport'))
    for k in ('sport', 'sub_sport', 'bike_sport', 'manufacturer', 'product', 'gender'):
        if k in meta and not isinstance(meta[k], (str, int, float)):
            meta[k] = str(meta[k])


#: What fitdecode raises on a damaged file besides its FitError: a raw ``struct.error`` (a
#: chained file's next header longer than its bytes), ``ValueError('size')`` (a field
#: definition of size 0), lookup and decoding errors.
_FIT_DAMAGE = (struct.error, ValueError, EOFError, IndexError, KeyError, UnicodeDecodeError,
               OverflowError)


def read_fit(path):
    """Read the ``record`` messages of a FIT activity (needs ``fitdecode``).

    Also kept in ``Ride.meta``: manufacturer/product, sport and sub-sport, the user profile
    (weight, gender, age, height, resting and maximal heart rate), the training targets
    (FTP, maximal and threshold heart rate), a bike profile's weight, the session's threshold
    power, and ``mtb_dynamics`` when
    records carry Garmin's mountain-bike fields (grit/flow). A file that ends early or fails
    its CRC is read as far as it goes, with the reason in ``Ride.warnings``.
    """
    try:
        import fitdecode
    except ImportError as exc:        # pragma: no cover - depends on the install
        raise ValueError('reading FIT files needs the fitdecode package '
                         '(pip install fitdecode==0.11.0)') from exc
    import warnings as _warnings
    rows = {k: [] for k in ('t_s',) + FIELDS}
    meta, notes = {}, []

    def value(frame, *names):
        for name in names:
            if frame.has_field(name):
                v = frame.get_value(name, fallback=None)
                if isinstance(v, (tuple, list)):      # e.g. enhanced_speed as a tuple
                    v = v[0] if v else None
                if v is not None:
                    return v
        return None

    semicircle = 180.0 / 2 ** 31
    declared = None
    damage = (fitdecode.FitError,) + _FIT_DAMAGE
    if Path(path).stat().st_size == 0:
        raise ValueError(f'{path}: empty file (0 bytes), not a FIT file')
    with _warnings.catch_warnings(record=True) as caught:
        _warnings.simplefilter('always')
        try:
            with fitdecode.FitReader(str(path), check_crc=fitdecode.CrcCheck.WARN) as fit:
                for frame in fit:
                    if frame.frame_type == fitdecode.FIT_FRAME_HEADER and declared is None:
                        declared = getattr(frame, 'body_size', None)
                    if frame.frame_type != fitdecode.FIT_FRAME_DATA:
                        continue
                    if frame.name in FIT_META_MESSAGES:
                        _fit_meta(meta, frame.name, {f.name: f.value for f in frame.fields
                                                     if f.value is not None})
                        continue
                    if frame.name != 'record':
                        continue
                    ts = value(frame, 'timestamp')
                    if ts is None:
                        continue
                    if 'mtb_dynamics' not in meta and (frame.has_field('grit')
                                                       or frame.has_field('flow')):
                        meta['mtb_dynamics'] = True
                    lat, lon = value(frame, 'position_lat'), value(frame, 'position_long')
                    cad = value(frame, 'cadence')
                    row = [('t_s', _seconds(ts))] + [(key, np.nan if v is None else float(v))
                                                     for key, v in (
                        ('speed_mps', value(frame, 'enhanced_speed', 'speed')),
                        ('distance_m', value(frame, 'distance')),
                        ('elevation_m', value(frame, 'enhanced_altitude', 'altitude')),
                        ('power_w', value(frame, 'power')),
                        ('cadence_radps', None if cad is None else float(cad) * RPM),
                        ('heart_rate_bpm', value(frame, 'heart_rate')),
                        ('lat_deg', None if lat is None else lat * semicircle),
                        ('lon_deg', None if lon is None else lon * semicircle))]
                    for key, v in row:          # a whole row or none (columns stay aligned)
                        rows[key].append(v)
        except damage as exc:          # fitdecode's errors, and its raw ones on garbage
            if not rows['t_s']:
                raise ValueError(f'{path}: not a readable FIT file ({type(exc).__name__}: '
                                 f'{str(exc).splitlines()[0][:120] if str(exc) else ""})') \
                    from None
            notes.append(f'FIT file ends early or is damaged ({type(exc).__name__}: '
                         f'{str(exc).splitlines()[0][:120]}); read the first '
                         f'{len(rows["t_s"])} records')
    for w in caught:
        text = str(w.message)
        if 'crc' in text.lower():
            notes.append(f'FIT CRC check failed ({text.splitlines()[0][:120]}); the data were '
                         'read but may be corrupt')
    if not rows['t_s']:
        raise ValueError(f'{path}: no record messages with a timestamp (not an activity?)')
    start = _dt.datetime.fromtimestamp(rows['t_s'][0], _dt.timezone.utc)
    return _ride_from_columns(rows, f'fit:{Path(path).name}', start, meta, notes)


def _fit_crc(data, crc=0):
    table = (0x0000, 0xCC01, 0xD801, 0x1400, 0xF001, 0x3C00, 0x2800, 0xE401,
             0xA001, 0x6C00, 0x7800, 0xB401, 0x5000, 0x9C01, 0x8801, 0x4400)
    for byte in data:
        tmp = table[crc & 0xF]
        crc = ((crc >> 4) & 0x0FFF) ^ tmp ^ table[byte & 0xF]
        tmp = table[crc & 0xF]
        crc = ((crc >> 4) & 0x0FFF) ^ tmp ^ table[(byte >> 4) & 0xF]
    return crc


def write_fit(path, t_s, *, speed_mps=None, distance_m=None, elevation_m=None, power_w=None,
              cadence_rpm=None, heart_rate_bpm=None, lat_deg=None, lon_deg=None,
              start_time=_dt.datetime(2026, 5, 2, 8, 0, tzinfo=_dt.timezone.utc),
              sub_sport=None, weight_kg=None, manufacturer=255, profile=None, targets=None):
    """Write a minimal FIT activity (file_id + one ``record`` per sample); NaN = invalid.

    For tests and demos: FIT protocol 1.0 little-endian messages, header and file CRC.
    Stamps are whole seconds (FIT ``date_time``), rounded from ``start_time`` + t_s.
    ``sub_sport`` (a FIT profile number: 6 indoor_cycling, 7 road, 8 mountain, 58
    virtual_activity) writes a ``sport`` message (cycling); ``weight_kg`` a ``user_profile``.
    ``manufacturer``: the FIT manufacturer number of ``file_id`` (255 development, 1 garmin,
    260 zwift). ``profile``: more ``user_profile`` fields by FIT name (gender 0 female / 1
    male, age, resting_heart_rate, default_max_biking_heart_rate); ``targets``: a
    ``zones_target`` message (functional_threshold_power, max_heart_rate,
    threshold_heart_rate).
    """
    n = len(t_s)

    def col(x):
        return np.full(n, np.nan) if x is None else np.asarray(x, dtype=float)

    spd, dist, ele, pw, cad, hr, lat, lon = map(col, (speed_mps, distance_m, elevation_m,
                                                      power_w, cadence_rpm, heart_rate_bpm,
                                                      lat_deg, lon_deg))
    t0 = int((start_time - FIT_EPOCH).total_seconds())
    body = bytearray()
    # definition, local 0 = file_id (global 0): type enum, manufacturer uint16, time uint32
    body += struct.pack('<BBBHB', 0x40, 0, 0, 0, 3) + bytes([0, 1, 0x00, 1, 2, 0x84, 4, 4, 0x86])
    body += struct.pack('<BBHI', 0x00, 4, int(manufacturer), t0)
    if sub_sport is not None:      # local 2 = sport (global 12): sport, sub_sport enums
        body += struct.pack('<BBBHB', 0x42, 0, 0, 12, 2) + bytes([0, 1, 0x00, 1, 1, 0x00])
        body += struct.pack('<BBB', 0x02, 2, int(sub_sport))
    # local 3 = user_profile (global 3), local 4 = zones_target (global 7): (number, base type)
    user = dict(profile or {})
    if weight_kg is not None:
        user['weight'] = int(round(weight_kg * 10))       # uint16, scale 10
    for local, glob, fields, values in (
            (3, 3, dict(gender=(1, 0x00), age=(2, 0x02), weight=(4, 0x84),
                        resting_heart_rate=(8, 0x02), default_max_biking_heart_rate=(10, 0x02)),
             user),
            (4, 7, dict(max_heart_rate=(1, 0x02), threshold_heart_rate=(2, 0x02),
                        functional_threshold_power=(3, 0x84)), dict(targets or {}))):
        if not values:
            continue
        unknown = set(values) - set(fields)
        if unknown:
            raise ValueError(f'write_fit: no FIT field {sorted(unknown)} in this writer')
        names = list(values)
        body += struct.pack('<BBBHB', 0x40 | local, 0, 0, glob, len(names))
        for k in names:
            num, base = fields[k]
            body += bytes([num, 2 if base == 0x84 else 1, base])
        body += bytes([local]) + b''.join(
            struct.pack('<H' if fields[k][1] == 0x84 else '<B', int(values[k])) for k in names)
    # definition, local 1 = record (global 20)
    defs = [(253, 4, 0x86), (0, 4, 0x85), (1, 4, 0x85), (2, 2, 0x84), (5, 4, 0x86),
            (6, 2, 0x84), (7, 2, 0x84), (4, 1, 0x02), (3, 1, 0x02)]
    body += struct.pack('<BBBHB', 0x41, 0, 0, 20, len(defs))
    for d in defs:
        body += bytes(d)

    def scaled(x, scale, offset, invalid, hi):
        if not math.isfinite(x):
            return invalid
        return int(min(max(round((x + offset) * scale), 0), hi))

    for k in range(n):
        la = 0x7FFFFFFF if not math.isfinite(lat[k]) else int(round(lat[k] / 180.0 * 2 ** 31))
        lo = 0x7FFFFFFF if not math.isfinite(lon[k]) else int(round(lon[k] / 180.0 * 2 ** 31))
        body += struct.pack(
            '<BIiiHIHHBB', 0x01, t0 + int(round(float(t_s[k]))), la, lo,
            scaled(ele[k], 5, 500, 0xFFFF, 0xFFFE), scaled(dist[k], 100, 0, 0xFFFFFFFF,
                                                           0xFFFFFFFE),
            scaled(spd[k], 1000, 0, 0xFFFF, 0xFFFE), scaled(pw[k], 1, 0, 0xFFFF, 0xFFFE),
            scaled(cad[k], 1, 0, 0xFF, 0xFE), scaled(hr[k], 1, 0, 0xFF, 0xFE))
    header = struct.pack('<BBHI4s', 14, 0x10, 2132, len(body), b'.FIT')
    header += struct.pack('<H', _fit_crc(header))
    data = header + bytes(body)
    Path(path).write_bytes(data + struct.pack('<H', _fit_crc(data)))
    return Path(path)


# ----------------------------------------------------------------- GPX


def _local(tag):
    return tag.rsplit('}', 1)[-1].lower()


def haversine_m(lat1, lon1, lat2, lon2):
    """Great-circle distance [m] between points given in degrees (vectorised)."""
    p1, p2 = np.radians(lat1), np.radians(lat2)
    dp, dl = p2 - p1, np.radians(np.asarray(lon2) - np.asarray(lon1))
    a = np.sin(dp / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dl / 2) ** 2
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.minimum(a, 1.0)))


def _parse_time(text):
    text = text.strip()
    try:
        return float(text)
    except ValueError:
        pass
    if text.endswith('Z'):
        text = text[:-1] + '+00:00'
    return _seconds(_dt.datetime.fromisoformat(text))


def path_distance(lat, lon):
    """Cumulative great-circle distance [m] along positions (NaN where a fix is missing)."""
    ok = np.isfinite(lat) & np.isfinite(lon)
    if ok.sum() < 2:
        return np.full(len(lat), np.nan)
    la = np.interp(np.arange(len(lat)), np.flatnonzero(ok), lat[ok])
    lo = np.interp(np.arange(len(lon)), np.flatnonzero(ok), lon[ok])
    return np.concatenate(([0.0], np.cumsum(haversine_m(la[:-1], lo[:-1], la[1:], lo[1:]))))


def read_gpx(path, require_time=True):
    """Read the track points of a GPX file (all tracks and segments in order).

    With ``require_time`` false, points without a time are kept (t_s = NaN) and route points
    (``rtept``) count too: that is how a planned route/course is read (:func:`read_route`).
    A point whose time or position does not parse is skipped and counted in one warning.
    """
    rows = {k: [] for k in ('t_s',) + FIELDS}
    names = {'ele': 'elevation_m', 'power': 'power_w', 'powerinwatts': 'power_w',
             'watts': 'power_w', 'cad': 'cadence_radps', 'cadence': 'cadence_radps',
             'hr': 'heart_rate_bpm', 'heartrate': 'heart_rate_bpm', 'speed': 'speed_mps'}
    try:
        tree = ET.parse(str(path))
    except ET.ParseError as exc:
        raise ValueError(f'{path}: not valid GPX/XML: {exc}') from None
    skipped = []
    for pt in tree.iter():
        if _local(pt.tag) not in (('trkpt',) if require_time else ('trkpt', 'rtept')):
            continue
        vals = {}
        t = np.nan
        try:
            position = float(pt.get('lat', 'nan')), float(pt.get('lon', 'nan'))
        except ValueError as exc:
            skipped.append(f'position: {exc}')
            continue
        for el in pt.iter():
            name = _local(el.tag)
            if el is pt or el.text is None:
                continue
            if name == 'time' and not math.isfinite(t):
                try:
                    t = _parse_time(el.text)
                except ValueError as exc:
                    if require_time:
                        skipped.append(f'time: {exc}')
                    break
            elif name in names and names[name] not in vals:
                try:
                    vals[names[name]] = float(el.text)
                except ValueError:
                    pass
        if require_time and not math.isfinite(t):
            continue
        rows['t_s'].append(t)
        if 'cadence_radps' in vals:
            vals['cadence_radps'] *= RPM
        vals['lat_deg'], vals['lon_deg'] = position
        for k in FIELDS:
            if k != 'distance_m':
                rows[k].append(vals.get(k, np.nan))
    if not rows['t_s']:
        raise ValueError(f'{path}: no track points' + (' with a time' if require_time else ''))
    rows['distance_m'] = path_distance(np.array(rows['lat_deg']), np.array(rows['lon_deg']))
    return _ride_from_columns(rows, f'gpx:{Path(path).name}', warnings=_skipped_note(skipped))


def _skipped_note(skipped):
    """One warning for the track points skipped for an unreadable time or position."""
    if not skipped:
        return []
    return [f'{len(skipped)} track point(s) with an unreadable time or position skipped '
            f'(first: {skipped[0][:100]})']


# ----------------------------------------------------------------- TCX

TCX_FIELDS = {'altitudemeters': 'elevation_m', 'distancemeters': 'distance_m',
              'cadence': 'cadence_radps', 'speed': 'speed_mps', 'watts': 'power_w',
              'latitudedegrees': 'lat_deg', 'longitudedegrees': 'lon_deg'}


def read_tcx(path):
    """Read a Garmin Training Center (TCX) activity: ``Trackpoint`` elements in order.

    Time, position, ``AltitudeMeters``, ``DistanceMeters``, ``HeartRateBpm/Value``,
    ``Cadence`` and the ActivityExtension ``TPX`` ``Speed``/``Watts``, matched by local name.
    ``Activity Sport`` ("Biking", "Other") goes to ``Ride.meta['sport']``.
    """
    rows = {k: [] for k in ('t_s',) + FIELDS}
    try:
        tree = ET.parse(str(path))
    except ET.ParseError as exc:
        raise ValueError(f'{path}: not valid TCX/XML: {exc}') from None
    meta = {}
    for el in tree.iter():
        if _local(el.tag) == 'activity' and el.get('Sport'):
            meta['sport'] = 'cycling' if el.get('Sport').lower() == 'biking' \
                else el.get('Sport').lower()
            break
    skipped = []
    for pt in tree.iter():
        if _local(pt.tag) != 'trackpoint':
            continue
        vals, t = {}, np.nan
        for el in pt.iter():
            name = _local(el.tag)
            if el is pt or el.text is None or not el.text.strip():
                continue
            if name == 'time':
                try:
                    t = _parse_time(el.text)
                except ValueError as exc:
                    skipped.append(f'time: {exc}')
                    t = np.nan
                    break
            elif name == 'value' and 'heart_rate_bpm' not in vals:
                try:
                    vals['heart_rate_bpm'] = float(el.text)
                except ValueError:
                    pass
            elif name in TCX_FIELDS and TCX_FIELDS[name] not in vals:
                try:
                    vals[TCX_FIELDS[name]] = float(el.text)
                except ValueError:
                    pass
        if not math.isfinite(t):
            continue
        if 'cadence_radps' in vals:
            vals['cadence_radps'] *= RPM
        rows['t_s'].append(t)
        for k in FIELDS:
            rows[k].append(vals.get(k, np.nan))
    if not rows['t_s']:
        raise ValueError(f'{path}: no TCX track points with a time')
    d = np.array(rows['distance_m'])
    if np.isfinite(d).mean() < 0.5:
        rows['distance_m'] = path_distance(np.array(rows['lat_deg']), np.array(rows['lon_deg']))
    return _ride_from_columns(rows, f'tcx:{Path(path).name}', meta=meta,
                              warnings=_skipped_note(skipped))


def write_tcx(path, ride):
    """Write a :class:`Ride` as a TCX activity (Biking), e.g. to convert a FIT for tests."""
    t0 = ride.start_time or _dt.datetime(2026, 5, 2, 8, 0, tzinfo=_dt.timezone.utc)
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           '<TrainingCenterDatabase xmlns="http://www.garmin.com/xmlschemas/'
           'TrainingCenterDatabase/v2" xmlns:ns3="http://www.garmin.com/xmlschemas/'
           'ActivityExtension/v2">', '<Activities><Activity Sport="Biking">',
           f'<Id>{t0.isoformat()}</Id><Lap StartTime="{t0.isoformat()}"><Track>']

    def tag(name, x, fmt='.3f'):
        return f'<{name}>{x:{fmt}}</{name}>' if math.isfinite(x) else ''
    for k in range(len(ride)):
        when = (t0 + _dt.timedelta(seconds=float(ride.t_s[k]))).isoformat()
        pos = ''
        if math.isfinite(ride.lat_deg[k]) and math.isfinite(ride.lon_deg[k]):
            pos = (f'<Position><LatitudeDegrees>{ride.lat_deg[k]:.7f}</LatitudeDegrees>'
                   f'<LongitudeDegrees>{ride.lon_deg[k]:.7f}</LongitudeDegrees></Position>')
        hr = ride.heart_rate_bpm[k]
        ext = tag('ns3:Speed', ride.speed_mps[k]) + tag('ns3:Watts', ride.power_w[k], '.0f')
        out.append(
            f'<Trackpoint><Time>{when}</Time>{pos}{tag("AltitudeMeters", ride.elevation_m[k])}'
            f'{tag("DistanceMeters", ride.distance_m[k])}'
            + (f'<HeartRateBpm><Value>{hr:.0f}</Value></HeartRateBpm>' if math.isfinite(hr)
               else '')
            + tag('Cadence', ride.cadence_radps[k] / RPM, '.0f')
            + (f'<Extensions><ns3:TPX>{ext}</ns3:TPX></Extensions>' if ext else '')
            + '</Trackpoint>')
    out.append('</Track></Lap></Activity></Activities></TrainingCenterDatabase>')
    Path(path).write_text('\n'.join(out))
    return Path(path)


# ----------------------------------------------------------------- CSV

CSV_COLUMNS = {
    't_s': ('t_s', 'time_s', 'time', 'timestamp', 'secs', 'seconds'),
    'speed_mps': ('speed_mps', 'speed', 'v_mps'),
    'speed_kmh': ('speed_kmh', 'speed_kph'),
    'distance_m': ('distance_m', 'distance', 'dist_m'),
    'elevation_m': ('elevation_m', 'altitude_m', 'ele', 'elevation', 'altitude', 'alt_m'),
    'power_w': ('power_w', 'power', 'watts'),
    'cadence_rpm': ('cadence_rpm', 'cadence', 'cad'),
    'cadence_radps': ('cadence_radps',),
    'heart_rate_bpm': ('heart_rate_bpm', 'heart_rate', 'hr'),
    'lat_deg': ('lat_deg', 'lat', 'latitude'),
    'lon_deg': ('lon_deg', 'lon', 'lng', 'longitude'),
}


def read_csv(path):
    """Read a ride CSV with a header (column names in :data:`CSV_COLUMNS`)."""
    with open(path, newline='', encoding='utf-8-sig') as fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip().lower() for h in next(reader)]
        except StopIteration:
            raise ValueError(f'{path}: empty CSV') from None
        body = [r for r in reader if r and any(c.strip() for c in r)]
    idx = {}
    for key, names in CSV_COLUMNS.items():
        for name in names:
            if name in header:
                idx[key] = header.index(name)
                break
    if 't_s' not in idx:
        raise ValueError(f'{path}: no time column among {CSV_COLUMNS["t_s"]} (has {header})')

    def column(key, parse=float):
        if key not in idx:
            return None
        out = []
        for r in body:
            try:
                out.append(parse(r[idx[key]]))
            except (ValueError, IndexError):
                out.append(np.nan)
        return np.array(out, dtype=float)

    cols = {'t_s': column('t_s', _parse_time)}
    for key in FIELDS:
        c = column(key)
        if c is not None:
            cols[key] = c
    if 'speed_mps' not in cols and 'speed_kmh' in idx:
        cols['speed_mps'] = column('speed_kmh') / 3.6
    if 'cadence_radps' not in cols and 'cadence_rpm' in idx:
        cols['cadence_radps'] = column('cadence_rpm') * RPM
    if 'distance_m' not in cols and 'lat_deg' in cols and 'lon_deg' in cols:
        cols['distance_m'] = path_distance(cols['lat_deg'], cols['lon_deg'])
    return _ride_from_columns(cols, f'csv:{Path(path).name}')


def read_route(path):
    """(distance_m, elevation_m) of a route: GPX track/route, FIT course/activity, or CSV.

    A CSV needs ``distance_m`` (or ``distance_km``) and an elevation column, or ``lat``/``lon``.
    Distances are made increasing (repeated points dropped); missing elevation is flat.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f'route file {path} not found')
    suffix = p.suffix.lower()
    if suffix == '.gpx':
        r = read_gpx(p, require_time=False)
        d, z = r.distance_m, r.elevation_m
    elif suffix == '.fit':
        r = read_fit(p)
        d = r.distance_m if np.isfinite(r.distance_m).mean() > 0.5 else \
            path_distance(r.lat_deg, r.lon_deg)
        z = r.elevation_m
    elif suffix in ('.csv', '.txt'):
        with open(p, newline='', encoding='utf-8-sig') as fh:
            rows = list(csv.reader(fh))
        if not rows:
            raise ValueError(f'{path}: empty CSV')
        header = [h.strip().lower() for h in rows[0]]

        def col(*names, scale=1.0):
            for n in names:
                if n in header:
                    i = header.index(n)
                    return np.array([float(r[i]) if i < len(r) and r[i].strip() else np.nan
                                     for r in rows[1:]]) * scale
            return None
        d = col('distance_m', 'distance', 'dist_m')
        if d is None:
            d = col('distance_km', scale=1000.0)
        if d is None:
            lat, lon = col('lat', 'lat_deg', 'latitude'), col('lon', 'lon_deg', 'lng', 'longitude')
            if lat is None or lon is None:
                raise ValueError(f'{path}: a route CSV needs distance_m (or distance_km) or '
                                 f'lat/lon columns (has {header})')
            d = path_distance(lat, lon)
        z = col('elevation_m', 'altitude_m', 'ele', 'elevation', 'altitude')
        if z is None:
            z = np.zeros(len(d))
    else:
        raise ValueError(f'{path}: unknown route format {suffix!r} (GPX, FIT or CSV)')
    d = np.asarray(d, dtype=float)
    z = np.asarray(z, dtype=float)
    ok = np.isfinite(d)
    d, z = d[ok], z[ok]
    if np.isfinite(z).sum() < 2:
        z = np.zeros(len(d))
    z = fill_gaps(z)
    keep = np.concatenate(([True], np.diff(np.maximum.accumulate(d)) > 0))
    d, z = np.maximum.accumulate(d)[keep], z[keep]
    if len(d) < 2:
        raise ValueError(f'{path}: a route needs at least 2 distinct points')
    return d - d[0], z


def read_ride(path):
    """Read a FIT, TCX, GPX or CSV ride by its file suffix."""
    p = Path(path)
    if p.is_dir():
        raise FileNotFoundError(f'ride file {path} is a directory (FIT, TCX, GPX or CSV file '
                                'expected)')
    if not p.is_file():
        raise FileNotFoundError(f'ride file {path} not found')
    suffix = p.suffix.lower()
    if suffix == '.fit':
        return read_fit(p)
    if suffix == '.gpx':
        return read_gpx(p)
    if suffix == '.tcx':
        return read_tcx(p)
    if suffix in ('.csv', '.txt'):
        return read_csv(p)
    raise ValueError(f'{path}: unknown ride format {suffix!r} (FIT, TCX, GPX or CSV)')


def fill_gaps(x):
    """Interpolate NaN samples from their finite neighbours (unchanged if none or all)."""
    x = np.asarray(x, dtype=float)
    ok = np.isfinite(x)
    if ok.all() or not ok.any():
        return x
    idx = np.arange(len(x))
    return np.interp(idx, idx[ok], x[ok])
