"""CAN side of the rig: CiA 402 drive client (canopen), load-cell DAQ codec (cantools), safety logic."""
