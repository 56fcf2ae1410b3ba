"""The shipped example scene files (``rfwm scene --template --example NAME``): ``yard``, the
built-in scene of scenarios E1-E8 written as a scene file, and ``hall``, a warehouse hall with
a six-cornered lap, metal racks and three ceiling APs at 3.5 GHz.

Both are TOML in the format of :mod:`rfwm.sim_bridge.scene.scene_file`; reading ``yard``
gives exactly :func:`rfwm.sim_bridge.scene.description.default_scene`.
"""

from __future__ import annotations

YARD = """\
# rfwm scene file: the built-in yard (scenarios E1-E8 run on it).
# Edit it and pass it as --scene FILE to rfwm scene, channel, atlas, collect, drive and
# closed-loop. Lengths in metres, angles in degrees; x east, y north, z up.
format = "rfwm-scene-file"
version = 1
name = "yard"

[radio]
carrier_hz = 2.14e9          # 0.1 to 100 GHz
bandwidth_hz = 20e6          # 0.1 to 400 MHz
subcarriers = 16             # 1 to 1024

[array]                      # the planar array of every AP site
rows = 2                     # 1 to 16
cols = 4                     # 1 to 16
# spacing_m = 0.07           # element spacing; default: half a wavelength at the carrier
pattern = "tr38901"          # tr38901, iso, dipole, hw_dipole

[ground]
size = [24.0, 20.0]          # centred on the origin
material = "medium_dry_ground"

[road]
# the lap: a polygon, counter-clockwise, each corner rounded with corner_radius
corners = [[-4.5, -2.5], [4.5, -2.5], [4.5, 2.5], [-4.5, 2.5]]
corner_radius = 1.5          # 0.5 to 50 m; the arcs must fit on the edges
width = 0.5                  # 0.3 to 1 m (the robot leaves the road 0.5 m off the centre line)
markers = 20                 # crossing markers, evenly spaced (progress reward)
start = 0.0                  # arc length of the start along the lap

# objects: boxes in ITU-R P.2040 materials (concrete, brick, wood, metal, glass,
# plasterboard, marble, medium_dry_ground, very_dry_ground, wet_ground), kept 0.1 m off the road
[[objects]]
name = "wall_south"
center = [0.0, -9.0, 1.5]
size = [22.0, 0.25, 3.0]
material = "brick"
color = [0.62, 0.32, 0.24]

[[objects]]
name = "wall_north"
center = [0.0, 9.0, 1.5]
size = [22.0, 0.25, 3.0]
material = "brick"
color = [0.62, 0.32, 0.24]

[[objects]]
name = "wall_west"
center = [-11.0, 0.0, 1.5]
size = [0.25, 18.0, 3.0]
material = "brick"
color = [0.62, 0.32, 0.24]

[[objects]]
name = "wall_east"
center = [11.0, 0.0, 1.5]
size = [0.25, 18.0, 3.0]
material = "brick"
color = [0.62, 0.32, 0.24]

[[objects]]
name = "building_infield"
center = [0.0, 0.0, 1.0]
size = [3.0, 1.0, 2.0]
material = "concrete"
color = [0.55, 0.55, 0.55]

[[objects]]
name = "building_north"
center = [-6.0, 6.2, 2.5]
size = [5.0, 3.0, 5.0]
material = "concrete"
color = [0.55, 0.55, 0.55]

[[objects]]
name = "pillar_ne"
center = [6.5, 3.8, 2.0]
size = [0.4, 0.4, 4.0]
material = "concrete"
color = [0.55, 0.55, 0.55]

[[objects]]
name = "pillar_sw"
center = [-6.5, -3.8, 2.0]
size = [0.4, 0.4, 4.0]
material = "concrete"
color = [0.55, 0.55, 0.55]

[[objects]]
name = "pillar_se_metal"
center = [6.8, -3.6, 1.5]
size = [0.2, 0.2, 3.0]
material = "metal"
color = [0.7, 0.72, 0.76]

[[objects]]
name = "crate_1"
center = [-2.5, -4.1, 0.4]
size = [0.8, 0.8, 0.8]
material = "wood"
yaw_deg = 17.188733853924695   # 0.3 rad
color = [0.55, 0.4, 0.22]

[[objects]]
name = "crate_2"
center = [3.0, 3.9, 0.3]
size = [0.6, 0.6, 0.6]
material = "wood"
color = [0.55, 0.4, 0.22]

[[objects]]
name = "container"
center = [7.5, 0.0, 1.3]
size = [2.4, 6.0, 2.6]
material = "metal"
color = [0.7, 0.72, 0.76]

[[objects]]
name = "pavilion_glass"
center = [-8.0, -1.0, 1.5]
size = [0.1, 4.0, 3.0]
material = "glass"
color = [0.55, 0.75, 0.85]

[[objects]]
name = "cabinet"
center = [2.0, -6.5, 1.0]
size = [1.2, 0.6, 2.0]
material = "metal"
color = [0.7, 0.72, 0.76]

# AP sites: the array centre and where it faces (look_at, or azimuth_deg from east
# counter-clockwise with downtilt_deg below the horizon)
[[ap_sites]]
name = "ap_sw"
position = [-10.6, -8.6, 6.8]
look_at = [0.0, 0.0, 0.0]

[[ap_sites]]
name = "ap_ne"
position = [10.6, 8.6, 6.8]
look_at = [0.0, 0.0, 0.0]

[[ap_sites]]
name = "ap_n"
position = [2.0, 8.6, 6.8]
look_at = [2.0, 0.0, 0.0]
"""

HALL = """\
# rfwm scene file: a warehouse hall with a six-cornered lap, metal racks in the infield,
# a glass office and three ceiling-mounted APs at 3.5 GHz.
format = "rfwm-scene-file"
version = 1
name = "hall"

[radio]
carrier_hz = 3.5e9
bandwidth_hz = 20e6
subcarriers = 16

[array]
rows = 2
cols = 4
pattern = "tr38901"

[ground]
size = [20.0, 16.0]
material = "medium_dry_ground"

[road]
corners = [[-6.0, -3.0], [2.0, -4.0], [6.0, -1.0], [5.0, 3.0], [-1.0, 4.0], [-6.0, 2.0]]
corner_radius = 1.5
width = 0.5
markers = 20
start = 0.0

[[objects]]
name = "wall_south"
center = [0.0, -7.5, 2.0]
size = [19.0, 0.3, 4.0]
material = "concrete"
color = [0.6, 0.6, 0.6]

[[objects]]
name = "wall_north"
center = [0.0, 7.5, 2.0]
size = [19.0, 0.3, 4.0]
material = "concrete"
color = [0.6, 0.6, 0.6]

[[objects]]
name = "wall_west"
center = [-9.5, 0.0, 2.0]
size = [0.3, 15.0, 4.0]
material = "concrete"
color = [0.6, 0.6, 0.6]

[[objects]]
name = "wall_east"
center = [9.5, 0.0, 2.0]
size = [0.3, 15.0, 4.0]
material = "concrete"
color = [0.6, 0.6, 0.6]

[[objects]]
name = "rack_west"
center = [-2.0, 0.0, 1.2]
size = [3.0, 0.6, 2.4]
material = "metal"
color = [0.7, 0.72, 0.76]

[[objects]]
name = "rack_east"
center = [2.0, 0.5, 1.2]
size = [0.6, 2.5, 2.4]
material = "metal"
yaw_deg = 20.0
color = [0.7, 0.72, 0.76]

[[objects]]
name = "office_glass"
center = [-8.0, -5.6, 1.5]
size = [2.5, 2.0, 3.0]
material = "glass"
color = [0.55, 0.75, 0.85]

[[objects]]
name = "partition"
center = [8.2, 3.5, 1.25]
size = [0.1, 4.0, 2.5]
material = "plasterboard"
color = [0.85, 0.85, 0.8]

[[objects]]
name = "pallets"
center = [7.0, -5.5, 0.4]
size = [1.2, 1.0, 0.8]
material = "wood"
color = [0.55, 0.4, 0.22]

[[ap_sites]]
name = "ap_w"
position = [-9.0, 0.0, 4.5]
azimuth_deg = 0.0
downtilt_deg = 20.0

[[ap_sites]]
name = "ap_se"
position = [7.0, -7.0, 4.5]
azimuth_deg = 120.0
downtilt_deg = 25.0

[[ap_sites]]
name = "ap_ceiling"
position = [3.0, 5.5, 4.8]
look_at = [3.0, 0.0, 0.0]
"""

EXAMPLES = {"yard": YARD, "hall": HALL}
