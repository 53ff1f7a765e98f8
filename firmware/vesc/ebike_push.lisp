; ebike_push.lisp: stream the VESC's IMU and speed to ebike-viz, stamped with the
; controller's own clock (docs/vesc.md, "Push mode").
;
; MIT License. Copyright (c) 2026 the ebike-viz authors.
; Permission is hereby granted, free of charge, to any person obtaining a copy of this
; software and associated documentation files (the "Software"), to deal in the Software
; without restriction, including without limitation the rights to use, copy, modify,
; merge, publish, distribute, sublicense, and/or sell copies of the Software, and to
; permit persons to whom the Software is furnished to do so, subject to the following
; conditions: the above copyright notice and this permission notice shall be included in
; all copies or substantial portions of the Software.
; THE SOFTWARE IS PROVIDED "AS IS", WITHOUT WARRANTY OF ANY KIND, EXPRESS OR IMPLIED.
;
; Written for ebike-viz from the documented LispBM extensions; no VESC code is used.
; It only reads sensors and sends data: it never commands the motor.
;
; Each packet is a CUSTOM_APP_DATA (36) payload of 49 bytes, big-endian:
;   0  "EB"            magic
;   2  u8   1          layout version
;   3  u16  tick-hz    ticks per second of the clock below
;   5  u32  systime    the controller's clock (ticks)
;   9  f32 x3          accelerometer x, y, z (g), chip axes
;  21  f32 x3          gyro x, y, z (deg/s)
;  33  f32 x3          roll, pitch, yaw (rad), the firmware's AHRS and signs
;  45  f32             speed (m/s), from ERPM, poles, gearing and wheel size

(def tick-hz 10000)  ; the ChibiOS system tick of a VESC: (systime) counts at 10 kHz
(def period 0.005)   ; about 200 Hz: the sleep plus the loop's own time

(def buf (bufcreate 49))
(bufset-u8 buf 0 69)   ; E
(bufset-u8 buf 1 66)   ; B
(bufset-u8 buf 2 1)
(bufset-u16 buf 3 tick-hz)

(defun put3 (offset v)
  (progn
    (bufset-f32 buf offset (ix v 0))
    (bufset-f32 buf (+ offset 4) (ix v 1))
    (bufset-f32 buf (+ offset 8) (ix v 2))))

(loopwhile t
  (progn
    (bufset-u32 buf 5 (systime))
    (put3 9 (get-imu-acc))
    (put3 21 (get-imu-gyro))
    (put3 33 (get-imu-rpy))
    (bufset-f32 buf 45 (get-speed))
    (send-data buf)
    (sleep period)))
