/* The walking controller's entry points (walking.c, which documents each; bound by
   bipedsym.control.compiled_walking). walk_control is a control_fn of the compiled loop
   (sample_loop.h); the others serve WalkingController's methods and the tests. */
#ifndef BIPEDSYM_WALKING_H
#define BIPEDSYM_WALKING_H

int walk_control(void* state, double t, const double* q, const double* qd, double* cmd);
void walk_swing_path(void* state, double phase, const double* hip, const double* tips, double com, double v,
                     double* out);
double walk_knee_goal(void* state, double x, double y);
void walk_kinematics(const void* state, const double* q, const double* qd, double* out);
void walk_leg_ik(const void* state, double dx, double dy, double* out);
double walk_terrain_height(void* state, double x);
long long walk_state_size(void);

#endif
