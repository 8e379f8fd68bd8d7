"""Files in and out: the package's readers and writers of data files (layer *io*, above the numerics).

* :mod:`studio.io.csv` -- the one CSV reader (targets, identification records; lab forms: units in the
  header, ';' or tab with decimal commas, quoted names, resampling) and its writer;
* :mod:`studio.io.signals` -- the entry point for signal files (CSV or RPC III), with units and notes;
* :mod:`studio.io.units` -- the units a file's header may give and their conversion factors;
* :mod:`studio.io.rpc3` -- MTS RPC III time histories (`.rsp`, `.tim`), through the rpc3-file package;
* :mod:`studio.io.drive` -- the drive file a rig plays (CSV and RPC III) and the predicted responses;
* :mod:`studio.io.identification` -- identified models: ``model.npz``, the ``[plant]`` TOML fragment and the
  ``studio identify`` output folder.

Numerical stages never read files; they take arrays, and these modules turn files into arrays (with
errors that name the file, the line and the column) and results into files.
"""
