"""Files in and out: the package's readers and writers of data files (layer *io*, above the numerics).

* :mod:`studio.io.csv` -- the one CSV reader (targets, identification records) and its writer;
* :mod:`studio.io.identification` -- identified models: ``model.npz``, the ``[plant]`` TOML fragment, the
  ``studio identify`` output folder, and the design model of a problem whose ``[plant]`` names a record.

Numerical stages never read files; they take arrays, and these modules turn files into arrays (with
errors that name the file, the line and the column) and results into files.
"""
