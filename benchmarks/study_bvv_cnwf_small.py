from infotaxis_bench.studies import Arm, Study

study = Study(
    name="bald_vs_variance_cnwf_small",
    scenario="circle",
    arms=Arm.product(
        acquisition=["bald", "variance", "random"], controller="global_waypoint", surrogate="cnwf"
    ),
    n_robots=5,
    n_iterations=6,
    n_trials=32,
    seed=0,
    init="uniform",
    n_source=8,
    n_field=4,
)
