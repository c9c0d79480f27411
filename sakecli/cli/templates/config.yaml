# An example embedding config, written by `sake init`.  Run it with
#
#   sake run config.yaml          # every stage; run it again and every stage is skipped
#   sake view run                 # an interactive page of the result (needs: pip install "sakecli[view]")
#
# Every path is relative to this file's folder.  Any key can be changed for one run with
# --set key.sub=value (e.g. --set graph.k=12).  `sake inspect run/embedding.h5` shows what was written.

output: run                      # folder for this run's artifacts (graph.h5 ... embedding.h5)
data:
  path: roll.h5                  # your points: .npy, .csv/.txt, .h5/.hdf5, .zarr or .mat
  dataset: X                     # the (n, D) array in the HDF5 file
  truth: U                       # optional ground-truth coordinates: affine_error and rigid_error against them
  # generator: swiss_roll        # or a built-in synthetic set instead of path (then n, seed, noise, params)
  # n: 2000
  # images: folder/              # or a folder of images, one point per image
dim: 2                           # the target dimension d (`sake dimension config.yaml` estimates it)
graph:
  k: null                        # valence of the kNN graph (null: chosen from the data's noise level)
  denoise: auto                  # noisy points are projected onto their manifold first (none: never)
neighborhoods:
  K: null                        # geodesic neighbourhood size (null: chosen from the data's noise level)
solve:
  rescale: true                  # true lengths (false: unit-variance coordinates)
  landmarks: auto                # large inputs: solve on well-spread landmarks and place the rest
engine:
  kind: local                    # or dask (needs: pip install "sakecli[dask]")
