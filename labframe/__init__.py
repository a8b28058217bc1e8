"""labframe: the ground floor the three science packages stand on.

Nothing here knows about microrheology, calibration or chains, and nothing here imports
``microrheo``, ``calib`` or ``chainshape``:

* :mod:`labframe.errors` - :class:`InputError` (file, key, expected), :class:`PlausibilityWarning`,
  range and column checks, exit codes;
* :mod:`labframe.constants` - physical constants;
* :mod:`labframe.records` - atomic writers, staged outputs, ``record.json``, the unit rule of
  record keys (:func:`~labframe.records.check_record_units`);
* :mod:`labframe.jsonschemas` - the JSON Schemas of the records (``labframe/schemas/``, one per
  package) and their validation on write (a bug) and on read (an :class:`InputError`);
* :mod:`labframe.tiff` - OME-TIFF writing (:func:`~labframe.tiff.write_ome_tiff`);
* :mod:`labframe.cli` - the command-line frame (error policy, output-folder policy with
  ``--overwrite``, ``-o/--out/--output``, ``--quiet``/``--verbose``, warnings once, sub-command
  groups);
* :mod:`labframe.tables` - the one reader of lab CSV tables;
* :mod:`labframe.columns` - the column-name contract of the tables that flow between commands;
* :mod:`labframe.htmlreport` - self-contained HTML report pages;
* :mod:`labframe.figures` - figures outside pyplot (plot functions return them, commands save them);
* :mod:`labframe.logs` - a logger's level changed for one block only; the running command's
  verbosity (:func:`~labframe.logs.progress_enabled`).
"""

from labframe.errors import InputError, PlausibilityWarning
from labframe.records import toolkit_version

__version__ = toolkit_version()

__all__ = ["InputError", "PlausibilityWarning", "__version__"]
