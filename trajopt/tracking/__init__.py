"""Flying a plan: toppra retiming (``retime``) and the PID tracker on the double integrator
(``tracker``)."""
