"""Row indices of the per-instance parameter array ``params[NPARAM, B]`` (rows = parameters, columns = instances,
so that threads of consecutive instances read consecutive addresses). Plain integers, shared by host and kernels."""

THORAX_MASS = 0
THORAX_AX = 1  # semi-axes a, b, c in rows 1..3
SPAN = 4
CHORD_MAX = 5
WING_MASS = 6
LE_FRACTION = 7
LE_RADIUS = 8
ROOT_X = 9  # right-wing root position in rows 9..11 (left wing mirrored)
STROKE_PLANE = 12  # rad
OMEGA = 13
GRAVITY_X = 14  # rows 14..16
AIR_DENSITY = 17
DT = 18
MEMBRANE_AREA = 19  # area of one wing membrane (for the areal density)
# time laws: 7 rows each: offset, a1..a3 (cos), b1..b3 (sin)
LAW_ROWS = 7
LAW_FLAP = 20
LAW_PITCH = LAW_FLAP + LAW_ROWS
LAW_TORSION = LAW_PITCH + LAW_ROWS
LAW_BEND_Y = LAW_TORSION + LAW_ROWS
LAW_BEND_Z = LAW_BEND_Y + LAW_ROWS
# strain profiles alpha1, alpha2 per strain component (torsion, bending_y, bending_z)
PROFILE = LAW_BEND_Z + LAW_ROWS  # rows PROFILE + 2*c, PROFILE + 2*c + 1
WIND_X = PROFILE + 6  # rows WIND_X..+2
C_ROT = WIND_X + 3
AC_FRACTION = C_ROT + 1
NPARAM = AC_FRACTION + 1

# global (not per-instance) switches
PROFILE_NONE = 0
PROFILE_EXP_SATURATING = 1
PROFILE_UNIFORM = 2
CHORD_UNIFORM = 0
CHORD_ELLIPTIC = 1
MODE_FREE = 0
MODE_TETHERED = 1
MODE_PRESCRIBED = 2
COEF_DICKINSON = 0
COEF_SINUSOIDAL = 1
COEF_WANG = 2
COEF_THIN_AIRFOIL = 3
AERO_STAT = 1  # bit mask of the aerodynamic terms switched on
AERO_ROT = 2
AERO_ADD = 4  # thorax acceleration given (kinematic checks, prescribed trajectories)
