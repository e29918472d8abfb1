"""Physical constants used by the models (SI units)."""

#: Volumetric enthalpy of fusion of ice, as the paper uses it (Sec. IV A). [J m-3]
L_FUS_J_M3 = 303e6
#: Melting ice temperature. [°C]
T_ICE_C = 0.0
#: Density of glacier ice (the paper's L_fus = 303 MJ m-3 = 334 kJ/kg x 907 kg/m3;
#: 917 kg/m3 is pure ice at 0 °C; the conversions below take the density as an argument).
#: [kg m-3]
RHO_ICE_KG_M3 = 917.0
#: Density of liquid water. [kg m-3]
RHO_WATER_KG_M3 = 1000.0
#: Seconds in a day. [s]
SECONDS_PER_DAY = 86400.0
