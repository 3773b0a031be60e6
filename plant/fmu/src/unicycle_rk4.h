/* RK4 of the front-point unicycle (2.2) over a communication step with (v, w) held: the same
 * operations, in the same order, as formation/integrate.py rk4_unicycle (so that, compiled with
 * -ffp-contract=off, the FMUs give the native plant's numbers bit for bit). Shared by the FMI 2.0
 * robot (robot.c) and the FMI 3.0 one (built by plant/fmus.py). */
#ifndef FORMATION_UNICYCLE_RK4_H
#define FORMATION_UNICYCLE_RK4_H
#include <math.h>

static void unicycle_rk4(double *px, double *py, double *pth, double v, double w, double d, double h, int sub) {
    if (sub < 1) sub = 1;
    double step = h / sub, half = 0.5 * step, sixth = step / 6.0;
    double x = *px, y = *py, th = *pth;
    for (int i = 0; i < sub; i++) {
        double c = cos(th), s = sin(th);
        double a1 = v * c - d * w * s, b1 = v * s + d * w * c, c1 = w;
        double th2 = th + half * c1; c = cos(th2); s = sin(th2);
        double a2 = v * c - d * w * s, b2 = v * s + d * w * c, c2 = w;
        double th3 = th + half * c2; c = cos(th3); s = sin(th3);
        double a3 = v * c - d * w * s, b3 = v * s + d * w * c, c3 = w;
        double th4 = th + step * c3; c = cos(th4); s = sin(th4);
        double a4 = v * c - d * w * s, b4 = v * s + d * w * c, c4 = w;
        x = x + sixth * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
        y = y + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4);
        th = th + sixth * (c1 + 2.0 * c2 + 2.0 * c3 + c4);
    }
    *px = x; *py = y; *pth = th;
}
#endif
