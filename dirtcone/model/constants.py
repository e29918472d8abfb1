"""Physical constants used by the models (SI units)."""

#: Volumetric enthalpy of fusion of ice, as the paper uses it (Sec. IV A). [J m-3]
L_FUS_J_M3 = 303e6
#: Melting ice temperature. [°C]
T_ICE_C = 0.0
#: Specific enthalpy of fusion of ice. [J kg-1]
L_FUS_J_KG = 334e3
#: Density of the ice, the one the paper's volumetric L_fus implies: 303 MJ m-3 / 334 kJ kg-1
#: = 907 kg m-3 (pure ice at 0 °C is 917; conversions take the density as an argument, so
#: this choice keeps ice thickness, melt energy and water equivalent consistent). [kg m-3]
RHO_ICE_KG_M3 = L_FUS_J_M3 / L_FUS_J_KG
#: Density of liquid water. [kg m-3]
RHO_WATER_KG_M3 = 1000.0
#: Seconds in a day. [s]
SECONDS_PER_DAY = 86400.0
