# NAVSIM EPDMS sub-scores of one trajectory (spec/epdms_navsim.md §4, §5). NaN = undefined
# (e.g. EC without a previous frame, or a sub-score filtered by the human filter).
# Multipliers: nc {0, 0.5, 1}, dac {0, 1}, ddc {0, 0.5, 1}, tlc {0, 1}.
# Weighted: ep [0, 1] (weight 5), ttc {0, 1} (5), lk {0, 1} (2), hc {0, 1} (2), ec {0, 1} (2).
float64 nc
float64 dac
float64 ddc
float64 tlc
float64 ep
float64 ttc
float64 lk
float64 hc
float64 ec
# Aggregates: EPDMS (v2, per frame) and PDMS (v1), in [0, 1].
float64 epdms
float64 pdms
# Version string of the metric implementation that produced these numbers.
string metric_version
