"""Column names of the tables that flow between steps (the DataFrame contract).

Units are part of the names. A name is never both an index level and a column: every table the
toolkit returns or writes has a plain RangeIndex.
"""

# tracks.csv (microrheo track)
FRAME = "frame"  #: frame number, int (0-based)
PARTICLE = "particle"  #: trajectory id, int
T_S = "t_s"  #: time of the frame, s
X_UM, Y_UM, Z_UM = "x_um", "y_um", "z_um"  #: drift-corrected positions, um
X_PX, Y_PX, Z_PX = (
    "x",
    "y",
    "z",
)  #: positions in pixels (z in slices), trackpy's names. In a features table (input of
#: linking): as located. In tracks.csv: the drift-corrected positions, x = x_um / pixel size
#: (tracks.csv before this convention, with no x_px column, held the located positions here)
X_LOCATED_PX, Y_LOCATED_PX, Z_LOCATED_PX = (
    "x_px",
    "y_px",
    "z_px",
)  #: tracks.csv: positions in pixels as located, not drift-corrected (z in slices)
MASS, SIZE, ECC, SIGNAL = "mass", "size", "ecc", "signal"  #: trackpy feature properties

# msd.csv (microrheo msd)
LAG_S = "lag_s"
MSD_UM2 = "msd_um2"
MSD_SEM_UM2 = "msd_sem_um2"
N_INDEPENDENT = "n_independent"

# moduli.csv (microrheo gser)
OMEGA_RAD_S = "omega_rad_s"
G_STORAGE_PA = "G_storage_Pa"
G_LOSS_PA = "G_loss_Pa"
G_STORAGE_LOW_PA, G_STORAGE_HIGH_PA = "G_storage_low_Pa", "G_storage_high_Pa"
G_LOSS_LOW_PA, G_LOSS_HIGH_PA = "G_loss_low_Pa", "G_loss_high_Pa"

# contours.csv (chainshape contour and chainshape sim)
CHAIN = "chain"
S_UM = "s_um"
