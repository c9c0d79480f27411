# Fig. 4 (geodesic distance correction): vertices of a triangulated spherical cap (half-angle 60 deg).
# Not developable: the truth is the azimuthal-equidistant map (exact distances to the cap's centre);
# the cap's exact geodesics are in sakecli.data.generators.spherical_cap_mesh.
output: ../runs/fig04_spherical_cap
data:
  generator: spherical_cap
  params: {n_rings: 12, radius: 1.0}
dim: 2
