float64[] positions
float64[] velocities
float64[] accelerations
float64[] effort
duration time_from_start
