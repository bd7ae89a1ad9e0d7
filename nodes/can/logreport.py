"""What reading one CAN log met: format, reader, bad lines (with line numbers), damage."""
from dataclasses import dataclass, field
import sys

#: Bad lines listed by number (all of them are counted).
MAX_LISTED = 20


class LogDamaged(ValueError):
    """A log that cannot be read at all (bad header, unknown variant): one line for the CLI."""


@dataclass
class LogReport:
    """Diagnostics of one log read.

    Attributes:
        path: the log file.
        format: ``candump``, ``asc``, ``blf``, ``trc``, ``csv`` or ``mf4``.
        variant: the flavour found (``candump -l``, ``candump -ta console``, ``TRC 2.1`` ...).
        reader: ``vectorised`` or ``python-can`` (the fallback).
        frames: frames read (before the channel filter).
        per_line: of these, frames read by the per-line parser (irregular lines).
        bad_lines: lines skipped because they are not a valid record of the format.
        bad: the first :data:`MAX_LISTED` bad lines as ``{line, text, error}`` (1-based line).
        truncated: the file ends inside a record or a binary block (decoded up to there).
        warnings: one-line messages (damage, truncation, fallbacks).
    """

    path: str = ''
    format: str = ''
    variant: str = ''
    reader: str = 'vectorised'
    frames: int = 0
    per_line: int = 0
    bad_lines: int = 0
    bad: list = field(default_factory=list)
    truncated: bool = False
    warnings: list = field(default_factory=list)

    def bad_line(self, number, text, error):
        """Count a skipped line (``number`` is 1-based)."""
        self.bad_lines += 1
        if len(self.bad) < MAX_LISTED:
            self.bad.append({'line': int(number), 'text': text.strip()[:120],
                             'error': str(error)[:200]})

    def warn(self, message):
        """Record a one-line warning (kept once)."""
        if message not in self.warnings:
            self.warnings.append(message)

    def as_dict(self):
        """JSON-ready form (the ``log`` object of ``can decode/stats/evaluate --json``)."""
        return {'format': self.format, 'variant': self.variant, 'reader': self.reader,
                'frames': self.frames, 'per_line_frames': self.per_line,
                'bad_lines': self.bad_lines,
                'bad_line_numbers': [b['line'] for b in self.bad], 'bad': list(self.bad),
                'truncated': self.truncated, 'warnings': list(self.warnings)}

    @classmethod
    def from_dict(cls, path, d):
        """Rebuild a report from :meth:`as_dict` output (for the one-line warning)."""
        return cls(path=str(path), format=d['format'], variant=d['variant'],
                   reader=d['reader'], frames=d['frames'], per_line=d['per_line_frames'],
                   bad_lines=d['bad_lines'], bad=list(d['bad']), truncated=d['truncated'],
                   warnings=list(d['warnings']))

    def summary_line(self):
        """One line for the console, or '' when nothing went wrong."""
        parts = []
        if self.bad_lines:
            numbers = ', '.join(str(b['line']) for b in self.bad[:5])
            more = ', ...' if self.bad_lines > 5 else ''
            parts.append(f'{self.bad_lines} bad line(s) skipped (line {numbers}{more})')
        parts.extend(self.warnings)
        return f'{self.path}: warning: ' + '; '.join(parts) if parts else ''


def require_frames(report):
    """Raise :class:`LogDamaged` when the log read by ``report`` held no CAN frame at all.

    An empty file, or a file of another kind given as a log (a CSV of other columns, a text
    whose every line is a bad line), would otherwise decode to nothing with exit code 0.
    """
    if report is None or report.frames:
        return
    if not report.bad_lines:
        raise LogDamaged(f'{report.path}: no CAN frame in the file (empty log)')
    first = report.bad[0] if report.bad else {'line': '?', 'error': ''}
    raise LogDamaged(f'{report.path}: no CAN frame read ({report.bad_lines} bad line(s), '
                     f'the first: line {first["line"]}: {first["error"]}): not a '
                     f'{report.format or "CAN"} log of frames?')


def warn_stderr(report):
    """Print the report's bad-line / damage warning as one line on stderr, if there is one."""
    line = report.summary_line() if report is not None else ''
    if line:
        print(line, file=sys.stderr)
