# Fig. 14 style, a model with thin parts: the camel (9.8k vertices, y up, head towards +z).  The feet
# are pinned and the head and neck are bent down by 35 degrees about x through the base of the neck;
# 30 inside poles add volume rigidity to the legs and the neck, and 30 refinement iterations make the
# result as rigid as ARAP (the poles' trusses included).
#
#   sake deform configs/fig14_camel.yaml --set poles=0 --set refine=0 --set output=runs/fig14_camel_plain
output: ../runs/fig14_camel
input: ../data/meshes/camel.off
neighborhoods: {K: 20}                 # 12 nearest neighbours leave the tail tip in pieces of its own
poles: 30
refine: 30
handles:
  - name: feet
    box: {min: [-1, -1, -1], max: [1, -0.45, 1]}
  - name: head
    box: {min: [-1, 0.2, 0.33], max: [1, 1, 1]}
    motion: {axis: [1, 0, 0], angle: 35, center: [0, 0.2, 0.3]}
